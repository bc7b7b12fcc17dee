"""Layers of DreamerV3: RMSNorm (scale only), truncated-normal fan-in init, linear and block-linear
layers, MLPs, and the CNN encoder/decoder for the depth maps.

Init: weights ~ truncated normal on +-2 sigma with sigma = 1.1368 sqrt(1 / fan_in) (1.1368 undoes
the variance lost to the truncation), biases zero, then the output scale (0 for the reward and value
heads, 0.01 for the policy). A block-linear layer's fan-in is its full input width, not the block's.
Shapes follow the legend in `dreamer/__init__.py`.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def trunc_normal_(weight: torch.Tensor, fan_in: int, scale: float = 1.0) -> torch.Tensor:
    std = 1.1368 * math.sqrt(1.0 / fan_in)
    with torch.no_grad():
        nn.init.trunc_normal_(weight, 0.0, std, -2 * std, 2 * std)
        weight.mul_(scale)
    return weight


class RMSNorm(nn.Module):
    """x / sqrt(mean(x^2) + eps) * scale over the last axis (or `dim`), computed in float32; no
    offset parameter."""

    def __init__(self, size: int, eps: float = 1e-4, dim: int = -1):
        super().__init__()
        self.scale = nn.Parameter(torch.ones(size))
        self.eps = eps
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.dim == -1:
            # The fused kernel: the update replays hundreds of norms in its sequential RSSM loops,
            # and the composite (square, mean, rsqrt, two products, casts) is ~8 CUDA kernels each.
            return F.rms_norm(x.float(), (x.shape[-1],), self.scale.float(), self.eps).to(x.dtype)
        y = x.float()
        y = y * torch.rsqrt(y.square().mean(self.dim, keepdim=True) + self.eps)
        scale = self.scale if self.dim == -1 else self.scale.view(-1, *[1] * (-1 - self.dim))
        return (y * scale).to(x.dtype)


def apply_layer(layer: nn.Module, x: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    """layer(x), with `weight` in place of the layer's own where given (a copy cast once for a loop,
    see RSSM.loop_weights); an int8 layer (int8.py) takes none."""
    return layer(x) if weight is None else layer(x, weight)


class Linear(nn.Linear):
    """`weight`, where given, replaces the layer's own (a copy cast once for a loop, see
    RSSM.loop_weights)."""

    def __init__(self, inp: int, out: int, outscale: float = 1.0):
        super().__init__(inp, out)
        trunc_normal_(self.weight, inp, outscale)
        nn.init.zeros_(self.bias)

    def forward(self, x: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        return F.linear(x, self.weight if weight is None else weight, self.bias)


class BlockLinear(nn.Module):
    """Block-diagonal linear layer: (..., G * I) -> (..., G * O), one (I, O) matrix per block.
    Fan-in for the init is the full input width G * I (as in the official code)."""

    def __init__(self, inp: int, out: int, blocks: int, outscale: float = 1.0):
        super().__init__()
        assert inp % blocks == 0 and out % blocks == 0, (inp, out, blocks)
        self.blocks = blocks
        self.weight = nn.Parameter(torch.empty(blocks, inp // blocks, out // blocks))
        self.bias = nn.Parameter(torch.zeros(out))
        trunc_normal_(self.weight, inp, outscale)

    def forward(self, x: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        lead = x.shape[:-1]
        x = x.reshape(-1, self.blocks, x.shape[-1] // self.blocks).transpose(0, 1)  # (G, n, I)
        y = torch.bmm(x, self.weight if weight is None else weight).transpose(0, 1)    # (n, G, O)
        return y.reshape(*lead, -1) + self.bias.to(y.dtype)


class Block(nn.Sequential):
    """Linear -> RMSNorm -> SiLU, the unit every DreamerV3 MLP is built from."""

    def __init__(self, inp: int, out: int, eps: float = 1e-4):
        super().__init__(Linear(inp, out), RMSNorm(out, eps), nn.SiLU())

    def forward(self, x: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        x = apply_layer(self[0], x, weight)
        return self[2](self[1](x))


class MLP(nn.Sequential):
    def __init__(self, inp: int, units: int, layers: int, eps: float = 1e-4):
        super().__init__(*[Block(inp if i == 0 else units, units, eps) for i in range(layers)])
        self.out_dim = units if layers else inp


class Conv(nn.Conv2d):
    """'same' convolution with the fan-in init (fan_in = in_channels * k * k)."""

    def __init__(self, inp: int, out: int, kernel: int, outscale: float = 1.0):
        super().__init__(inp, out, kernel, padding=kernel // 2)
        trunc_normal_(self.weight, inp * kernel * kernel, outscale)
        nn.init.zeros_(self.bias)


class ConvEncoder(nn.Module):
    """(N, H, W, Cin) images in [0, 1] -> (N, out_dim): per stage a stride-1 conv, a 2x2 max-pool,
    RMSNorm over channels and SiLU, with depth * mults channels; flattened at the end."""

    def __init__(self, shape: tuple, depth: int, mults: tuple, kernel: int, eps: float = 1e-4):
        super().__init__()
        H, W, C = shape
        chans = [C] + [depth * m for m in mults]
        self.convs = nn.ModuleList(Conv(a, b, kernel) for a, b in zip(chans[:-1], chans[1:]))
        self.norms = nn.ModuleList(RMSNorm(b, eps, dim=-3) for b in chans[1:])
        factor = 2 ** len(mults)
        assert H % factor == 0 and W % factor == 0, f"image {shape} not divisible by {factor}"
        self.out_dim = (H // factor) * (W // factor) * chans[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.permute(0, 3, 1, 2) - 0.5                         # (N, C, H, W), centred
        for conv, norm in zip(self.convs, self.norms):
            x = F.silu(norm(F.max_pool2d(conv(x), 2)))
        return x.flatten(1)


class ConvDecoder(nn.Module):
    """(N, F) features -> (N, H, W, Cout) images in [0, 1] (sigmoid). The first spatial map comes
    from a block-linear layer on deter (each block fills its own channel group, cheap for wide
    deter) plus an MLP on the stochastic latents, then nearest 2x upsampling + conv per stage."""

    def __init__(self, shape: tuple, deter: int, stoch_flat: int, units: int, depth: int,
                 mults: tuple, kernel: int, bspace: int, eps: float = 1e-4):
        super().__init__()
        H, W, C = shape
        factor = 2 ** len(mults)
        self.minres = (H // factor, W // factor)
        self.deter, self.bspace = deter, bspace
        chans = [depth * m for m in mults]
        top = chans[-1]
        assert top % bspace == 0, (top, bspace)
        size = self.minres[0] * self.minres[1] * top
        self.sp0 = BlockLinear(deter, size, bspace)
        self.sp1 = Block(stoch_flat, 2 * units, eps)
        self.sp2 = Linear(2 * units, size)
        self.spnorm = RMSNorm(top, eps, dim=-3)
        ins = chans[::-1]
        outs = chans[::-1][1:] + [C]
        self.convs = nn.ModuleList(Conv(a, b, kernel) for a, b in zip(ins, outs))
        self.norms = nn.ModuleList(RMSNorm(b, eps, dim=-3) for b in outs[:-1])
        self.top = top

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        N = feat.shape[0]
        h, w = self.minres
        g, c = self.bspace, self.top // self.bspace
        deter, stoch = feat[:, :self.deter], feat[:, self.deter:]
        x0 = self.sp0(deter).reshape(N, g, h, w, c).permute(0, 1, 4, 2, 3).reshape(N, g * c, h, w)
        x1 = self.sp2(self.sp1(stoch)).reshape(N, h, w, self.top).permute(0, 3, 1, 2)
        x = F.silu(self.spnorm(x0 + x1))                          # (N, top, h, w)
        for i, conv in enumerate(self.convs):
            x = conv(F.interpolate(x, scale_factor=2, mode='nearest'))
            if i < len(self.norms):
                x = F.silu(self.norms[i](x))
        return torch.sigmoid(x.float()).permute(0, 2, 3, 1)      # (N, H, W, C)
