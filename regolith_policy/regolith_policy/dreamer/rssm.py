"""Recurrent state-space model of DreamerV3: a block GRU over (deter, stoch, action) and 32
categorical latents with 1% unimix on the prior and the posterior.

    core:      deter' = blockGRU(deter, [Block(deter), Block(stoch), Block(a / max(1, |a|))])
    posterior: logits = Linear(Block([deter', embed]))            (1 layer)
    prior:     logits = Linear(Block(Block(deter')))              (2 layers)

Where `is_first`, deter, stoch and the previous action are zeroed before the step, so a sequence
that crosses an episode boundary starts the new episode from the initial state. The state is a
plain dict {'deter': (B, D), 'stoch': (B, S, C)}; nothing is hidden in the module.
Shapes follow the legend in `dreamer/__init__.py`.

The sequence loops (observe, imagine) cast the steps' matrix weights to the autocast dtype once per
loop instead of once per step (`loop_weights`); see there why.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import ModelConfig
from .distributions import OneHotDist
from .networks import Block, BlockLinear, Linear, RMSNorm, apply_layer

CORE_LAYERS = ('dynin0', 'dynin1', 'dynin2', 'dynhid', 'dyngru')
OBS_LAYERS = CORE_LAYERS + ('obs_block', 'obs_logits')
IMG_LAYERS = CORE_LAYERS + ('prior_blocks.0', 'prior_blocks.1', 'prior_logits')


class RSSM(nn.Module):
    def __init__(self, cfg: ModelConfig, embed: int, act_dim: int, prior: bool = True):
        super().__init__()
        D, h, S, C, G = cfg.deter, cfg.hidden, cfg.stoch, cfg.classes, cfg.blocks
        assert D % G == 0, (D, G)
        self.deter, self.stoch, self.classes, self.blocks = D, S, C, G
        self.unimix = cfg.unimix
        eps = cfg.norm_eps
        self.dynin0 = Block(D, h, eps)
        self.dynin1 = Block(S * C, h, eps)
        self.dynin2 = Block(act_dim, h, eps)
        # Each block sees its own slice of deter plus all three projected inputs.
        self.dynhid = BlockLinear(D + 3 * h * G, D, G)
        self.dynnorm = RMSNorm(D, eps)
        self.dyngru = BlockLinear(D, 3 * D, G)
        self.obs_block = Block(D + embed, h, eps)
        self.obs_logits = Linear(h, S * C)
        self.has_prior = prior
        if prior:  # only the world model's training and imagination need it, not acting
            self.prior_blocks = nn.Sequential(Block(D, h, eps), Block(h, h, eps))
            self.prior_logits = Linear(h, S * C)
        self.obs_step_fn = self.obs_step    # replaced by a torch.compile'd version on CUDA
        self.img_step_fn = self.img_step

    @property
    def feat_dim(self) -> int:
        return self.deter + self.stoch * self.classes

    def initial(self, batch: int, device=None) -> dict:
        device = device or self.obs_logits.weight.device
        return {'deter': torch.zeros(batch, self.deter, device=device),
                'stoch': torch.zeros(batch, self.stoch, self.classes, device=device)}

    def compile(self, **kw) -> None:
        self.obs_step_fn = torch.compile(self.obs_step, **kw)
        if self.has_prior:
            self.img_step_fn = torch.compile(self.img_step, **kw)

    # --- one step --------------------------------------------------------------------------------

    def loop_weights(self, names: tuple) -> dict:
        """The matrix weights of the layers `names` cast to the autocast dtype, for a loop that
        applies them at every step; {} where autocast is off or a layer has no plain weight (int8).
        Autocast casts a weight at every use unless its cache is on, and inside a CUDA graph
        capture it must be off: per update that is 64 + 15 casts of paper_proprio's ~44M step
        weights, and backward 64 float32 weight gradients, each added into the last. Cast once
        here, the steps' weight gradients sum in the compute dtype and are cast back once, as
        autocast's own cache does eagerly. Values are the same as per-step casts."""
        device = self.dynnorm.scale.device.type   # a float parameter whatever the layers are
        if not torch.is_autocast_enabled(device):
            return {}
        dtype = torch.get_autocast_dtype(device)
        out = {}
        for name in names:
            layer = self.get_submodule(name)
            linear = layer[0] if isinstance(layer, Block) else layer
            if not isinstance(linear, (Linear, BlockLinear)):
                return {}
            out[name] = linear.weight.to(dtype)
        return out

    def core(self, deter, stoch, action, w=None):
        """Block GRU: (B, D), (B, S, C), (B, A) -> (B, D); `w` from loop_weights, or None."""
        B, G = deter.shape[0], self.blocks
        w = w or {}
        action = action / action.abs().clamp(min=1.0).detach()
        x = torch.cat([self.dynin0(deter, w.get('dynin0')), self.dynin1(stoch.flatten(1), w.get('dynin1')),
                       self.dynin2(action, w.get('dynin2'))], -1)
        x = torch.cat([deter.reshape(B, G, -1).to(x.dtype), x[:, None].expand(B, G, -1)], -1)
        x = F.silu(self.dynnorm(apply_layer(self.dynhid, x.reshape(B, -1), w.get('dynhid'))))    # (B, D)
        gates = apply_layer(self.dyngru, x, w.get('dyngru')).float().reshape(B, G, 3, -1)   # (B, G, 3, D/G)
        reset, cand, update = (gates[:, :, i].reshape(B, -1) for i in range(3))
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)     # biased towards keeping the old state
        return update * cand + (1.0 - update) * deter.float()

    def obs_step(self, deter, stoch, action, embed, is_first, w=None):
        """Posterior step: previous state, previous action (B, A), embed (B, E), is_first (B,)
        -> deter (B, D), stoch sample (B, S, C), posterior logits (B, S, C). `w`: loop_weights
        of OBS_LAYERS, or None."""
        w = w or {}
        keep = (~is_first).to(deter.dtype)[:, None]
        deter, stoch, action = deter * keep, stoch * keep[..., None], action * keep
        deter = self.core(deter, stoch, action, w)
        x = self.obs_block(torch.cat([deter.to(embed.dtype), embed], -1), w.get('obs_block'))
        logits = apply_layer(self.obs_logits, x, w.get('obs_logits')).float().reshape(-1, self.stoch, self.classes)
        return deter, OneHotDist(logits, self.unimix).sample(), logits

    def img_step(self, deter, stoch, action, w=None):
        """Prior step: (B, D), (B, S, C), (B, A) -> deter, stoch sample, prior logits. `w`:
        loop_weights of IMG_LAYERS, or None."""
        deter = self.core(deter, stoch, action, w)
        logits = self.prior(deter, w)
        return deter, OneHotDist(logits, self.unimix).sample(), logits

    def prior(self, deter, w=None):
        """(..., D) -> (..., S, C) prior logits."""
        w = w or {}
        x = deter
        for i, block in enumerate(self.prior_blocks):
            x = block(x, w.get(f'prior_blocks.{i}'))
        x = apply_layer(self.prior_logits, x, w.get('prior_logits'))
        return x.float().reshape(*deter.shape[:-1], self.stoch, self.classes)

    # --- sequences -------------------------------------------------------------------------------

    def observe(self, state: dict, embed, prev_action, is_first) -> dict:
        """Filter a sequence: state at t = -1, embed (B, T, E), prev_action (B, T, A) (the action
        that led to each step), is_first (B, T) -> {'deter': (B, T, D), 'stoch': (B, T, S, C),
        'logits': (B, T, S, C)}."""
        deter, stoch = state['deter'], state['stoch']
        w = self.loop_weights(OBS_LAYERS)
        outs = []
        for t in range(embed.shape[1]):
            deter, stoch, logits = self.obs_step_fn(deter, stoch, prev_action[:, t], embed[:, t],
                                                    is_first[:, t], w)
            outs.append((deter, stoch, logits))
        deters, stochs, logits = (torch.stack(x, 1) for x in zip(*outs))
        return {'deter': deters, 'stoch': stochs, 'logits': logits}

    def imagine(self, state: dict, policy, horizon: int) -> tuple[dict, torch.Tensor]:
        """Roll the prior forward from N start states with actions from `policy(feat)`; returns
        the H + 1 states including the start {'deter': (N, H+1, D), 'stoch': (N, H+1, S, C)} and
        the action taken in each of them (N, H+1, A)."""
        deter, stoch = state['deter'], state['stoch']
        deters, stochs, actions = [deter], [stoch], []
        w = self.loop_weights(IMG_LAYERS)
        for _ in range(horizon):
            action = policy(self.feat(deter, stoch))
            deter, stoch, _ = self.img_step_fn(deter, stoch, action, w)
            deters.append(deter), stochs.append(stoch), actions.append(action)
        actions.append(policy(self.feat(deter, stoch)))
        return ({'deter': torch.stack(deters, 1), 'stoch': torch.stack(stochs, 1)},
                torch.stack(actions, 1))

    @staticmethod
    def feat(deter, stoch):
        """(..., D), (..., S, C) -> (..., F) features for the heads."""
        return torch.cat([deter, stoch.flatten(-2).to(deter.dtype)], -1)

    def kl_losses(self, post_logits, prior_logits, free_nats: float):
        """Dynamics and representation losses (B, T): KL summed over the S latents first, then
        clipped from below at `free_nats` per step (clipping per latent would free 32x more)."""
        post, prior = OneHotDist(post_logits, self.unimix), OneHotDist(prior_logits, self.unimix)
        post_sg = OneHotDist(post_logits.detach(), self.unimix)
        prior_sg = OneHotDist(prior_logits.detach(), self.unimix)
        dyn = post_sg.kl(prior).sum(-1)
        rep = post.kl(prior_sg).sum(-1)
        metrics = {'dyn_ent': prior_sg.entropy().sum(-1).mean(),
                   'rep_ent': post_sg.entropy().sum(-1).mean(), 'kl': dyn.detach().mean()}
        return dyn.clamp(min=free_nats), rep.clamp(min=free_nats), metrics
