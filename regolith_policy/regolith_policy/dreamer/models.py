"""The agent's networks over the building blocks of networks.py: the encoder, the decoder, the two-hot
reward and critic heads, the continue head and the actor; and the observation keys they model.
Shapes follow the legend in `dreamer/__init__.py`."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn

from .config import Space
from .distributions import Bernoulli, BoundedNormal, TwoHot, symlog, symlog_mse, twohot_bins
from .networks import MLP, ConvDecoder, ConvEncoder, Linear

FLAGS = ('reward', 'is_first', 'is_last', 'is_terminal')


# --- spaces and observations ---------------------------------------------------------------------

def agent_space(obs_space: dict) -> dict[str, Space]:
    """The keys the agent models: everything but reward/is_* and `log/` keys. Accepts Space,
    (shape, dtype) tuples or gymnasium Boxes; scalars become (1,) vectors."""
    out = {}
    for key, space in dict(obs_space).items():
        if key in FLAGS or key.startswith('log/'):
            continue
        if isinstance(space, Space):
            shape, dtype = tuple(space.shape), str(space.dtype)
        elif isinstance(space, tuple) and len(space) == 2 and isinstance(space[0], (tuple, list)):
            shape, dtype = tuple(space[0]), str(np.dtype(space[1]))
        else:  # gymnasium.spaces.Box or anything with shape and dtype
            shape, dtype = tuple(space.shape), str(np.dtype(space.dtype))
        if len(shape) not in (0, 1, 3):
            raise ValueError(f'observation {key!r}: shape {shape} is neither a vector nor HWC image')
        out[key] = Space(shape or (1,), dtype)
    if not out:
        raise ValueError('the observation space has no keys to model')
    return dict(sorted(out.items()))


def is_image(space: Space) -> bool:
    return len(space.shape) == 3


def image_float(x: torch.Tensor) -> torch.Tensor:
    """uint8 images -> [0, 1]; float images (e.g. normalized depth) are taken as already in [0, 1]."""
    return x.float() / 255.0 if x.dtype == torch.uint8 else x.float().clamp(0.0, 1.0)


# --- networks ------------------------------------------------------------------------------------

class Encoder(nn.Module):
    """obs dict with leading dims (...) -> (..., E): symlog + MLP over the concatenated vectors,
    CNN over the images concatenated along channels."""

    def __init__(self, space: dict[str, Space], cfg):
        super().__init__()
        self.vec_keys = [k for k, s in space.items() if not is_image(s)]
        self.img_keys = [k for k, s in space.items() if is_image(s)]
        self.out_dim = 0
        if self.vec_keys:
            dim = sum(math.prod(space[k].shape) for k in self.vec_keys)
            self.mlp = MLP(dim, cfg.units, cfg.enc_layers, cfg.norm_eps)
            self.out_dim += self.mlp.out_dim
        if self.img_keys:
            shapes = [space[k].shape for k in self.img_keys]
            assert len({s[:2] for s in shapes}) == 1, f'images need one resolution: {shapes}'
            shape = (*shapes[0][:2], sum(s[2] for s in shapes))
            self.cnn = ConvEncoder(shape, cfg.depth, cfg.mults, cfg.kernel, cfg.norm_eps)
            self.out_dim += self.cnn.out_dim

    def forward(self, obs: dict, lead: tuple) -> torch.Tensor:
        parts = []
        if self.vec_keys:
            x = torch.cat([obs[k].reshape(*lead, -1).float() for k in self.vec_keys], -1)
            parts.append(self.mlp(symlog(x)))
        if self.img_keys:
            x = torch.cat([image_float(obs[k]) for k in self.img_keys], -1)
            x = self.cnn(x.reshape(-1, *x.shape[len(lead):]))
            parts.append(x.reshape(*lead, -1))
        return torch.cat(parts, -1) if len(parts) > 1 else parts[0]


class Decoder(nn.Module):
    """(B, T, F) features -> per-key reconstruction losses (B, T)."""

    def __init__(self, space: dict[str, Space], feat_dim: int, cfg):
        super().__init__()
        self.space = space
        self.vec_keys = [k for k, s in space.items() if not is_image(s)]
        self.img_keys = [k for k, s in space.items() if is_image(s)]
        if self.vec_keys:
            self.mlp = MLP(feat_dim, cfg.units, cfg.dec_layers, cfg.norm_eps)
            self.heads = nn.ModuleList(Linear(self.mlp.out_dim, math.prod(space[k].shape))
                                       for k in self.vec_keys)
        if self.img_keys:
            shapes = [space[k].shape for k in self.img_keys]
            shape = (*shapes[0][:2], sum(s[2] for s in shapes))
            self.cnn = ConvDecoder(shape, cfg.deter, cfg.stoch * cfg.classes, cfg.units,
                                   cfg.depth, cfg.mults, cfg.kernel, cfg.dec_bspace, cfg.norm_eps)
            self.splits = [s[2] for s in shapes]
            self.img_shape = shape

    def loss(self, feat: torch.Tensor, obs: dict) -> dict[str, torch.Tensor]:
        B, T = feat.shape[:2]
        losses = {}
        if self.vec_keys:
            x = self.mlp(feat)
            for key, head in zip(self.vec_keys, self.heads):
                losses[key] = symlog_mse(head(x), obs[key].reshape(B, T, -1))
        if self.img_keys:
            recon = self.cnn(feat.reshape(B * T, -1)).reshape(B, T, *self.img_shape)
            for key, pred in zip(self.img_keys, recon.split(self.splits, -1)):
                target = image_float(obs[key])
                losses[key] = (pred - target).square().sum((-3, -2, -1))
        return losses


class TwoHotHead(nn.Module):
    """(..., F) -> TwoHot over symexp bins; zero-initialized output so predictions start at 0."""

    def __init__(self, inp: int, cfg, layers: int):
        super().__init__()
        self.mlp = MLP(inp, cfg.units, layers, cfg.norm_eps)
        self.out = Linear(self.mlp.out_dim, cfg.bins, outscale=cfg.head_outscale)
        self.register_buffer('bins', twohot_bins(cfg.bins), persistent=False)

    def forward(self, feat):
        return TwoHot(self.out(self.mlp(feat)), self.bins)


class ContinueHead(nn.Module):
    def __init__(self, inp: int, cfg):
        super().__init__()
        self.mlp = MLP(inp, cfg.units, cfg.con_layers, cfg.norm_eps)
        self.out = Linear(self.mlp.out_dim, 1)

    def forward(self, feat):
        return Bernoulli(self.out(self.mlp(feat))[..., 0])


class Actor(nn.Module):
    """(..., F) -> bounded normal over (..., A); output layer scaled by 0.01."""

    def __init__(self, inp: int, act_dim: int, cfg):
        super().__init__()
        self.mlp = MLP(inp, cfg.units, cfg.actor_layers, cfg.norm_eps)
        self.out = Linear(self.mlp.out_dim, 2 * act_dim, outscale=cfg.actor_outscale)
        self.min_std, self.max_std = cfg.min_std, cfg.max_std

    def forward(self, feat):
        mean, std = self.out(self.mlp(feat)).chunk(2, -1)
        return BoundedNormal(mean, std, self.min_std, self.max_std)
