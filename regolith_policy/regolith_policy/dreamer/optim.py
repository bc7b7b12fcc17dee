"""The one optimizer of DreamerV3: adaptive gradient clipping per tensor, then LaProp.

    g   <- g / max(1, |g| / (clip * max(pmin, |p|)))        AGC, norms per parameter tensor
    nu  <- beta2 nu + (1 - beta2) g^2                        RMS of the raw (clipped) gradient
    u   <- g / (sqrt(nu / (1 - beta2^t)) + eps)               normalize first (LaProp) ...
    mu  <- beta1 mu + (1 - beta1) u                          ... then momentum on the result
    p   <- p - lr_t mu / (1 - beta1^t),   lr_t = lr min(1, (t - 1) / warmup)

kind='adam' is the 2023 agent's optimizer instead (the one behind the official DMC curves): no AGC;
each parameter group's gradient scaled to at most `clip` in global norm (0: no clip), then Adam
(moments of the raw gradient, the update mu_hat / (sqrt(nu_hat) + eps)); a group may carry its own
eps and clip.

Written with foreach ops and the step count as a device tensor: no host sync and no Python branch
on values, so the whole update can be captured in a CUDA graph.
"""

from __future__ import annotations

import torch


class LaProp(torch.optim.Optimizer):
    def __init__(self, params, lr: float = 4e-5, warmup: int = 1000, agc: float = 0.3,
                 pmin: float = 1e-3, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-20,
                 kind: str = 'laprop', clip: float = 0.0):
        if kind not in ('laprop', 'adam'):
            raise ValueError(f"optimizer kind must be 'laprop' or 'adam', not {kind!r}")
        defaults = dict(lr=lr, warmup=warmup, agc=agc, pmin=pmin, beta1=beta1, beta2=beta2,
                        eps=eps, clip=clip)
        super().__init__(params, defaults)
        self.kind = kind
        for group in self.param_groups:
            for p in group['params']:   # allocated up front, never inside a graph capture
                self.state[p]['nu'] = torch.zeros_like(p, memory_format=torch.preserve_format)
                self.state[p]['mu'] = torch.zeros_like(p, memory_format=torch.preserve_format)
        device = self.param_groups[0]['params'][0].device
        self.count = torch.zeros((), dtype=torch.float32, device=device)   # updates done

    def lr_now(self, step: torch.Tensor, lr: float | None = None) -> torch.Tensor:
        """Learning rate of update number `step` (1-based): a linear ramp from 0 over `warmup` to
        `lr` (a parameter group's own, else the default)."""
        g = self.defaults
        lr = g['lr'] if lr is None else lr
        if not g['warmup']:
            return torch.full_like(step, lr)
        return lr * ((step - 1) / g['warmup']).clamp(max=1.0)

    @torch.no_grad()
    def step(self, closure=None) -> dict:
        """One update; returns device-tensor metrics (read them without syncing each one)."""
        assert closure is None
        self.count.add_(1)
        t = self.count
        factors, gnorms, pnorms, lrs = [], [], [], []
        for group in self.param_groups:
            params = [p for p in group['params'] if p.grad is not None]
            grads = [p.grad for p in params]
            nus = [self.state[p]['nu'] for p in params]
            mus = [self.state[p]['mu'] for p in params]
            b1, b2 = group['beta1'], group['beta2']

            if self.kind == 'adam':
                factor, gnorm, pnorm = global_clip_factors(grads, params, group['clip'])
            else:
                factor, gnorm, pnorm = agc_factors(grads, params, group['agc'], group['pmin'])
            grads = torch._foreach_mul(grads, list(factor.unbind()))

            torch._foreach_mul_(nus, b2)
            torch._foreach_addcmul_(nus, grads, grads, value=1 - b2)
            denom = torch._foreach_sqrt(torch._foreach_mul(nus, 1.0 / (1 - b2 ** t)))
            torch._foreach_add_(denom, group['eps'])
            lr = self.lr_now(t, group['lr'])
            if self.kind == 'adam':     # momentum of the gradient, normalized afterwards
                torch._foreach_lerp_(mus, grads, 1 - b1)
                step = torch._foreach_div(mus, denom)
            else:                       # LaProp: normalized first, momentum of the result
                torch._foreach_lerp_(mus, torch._foreach_div(grads, denom), 1 - b1)
                step = mus
            torch._foreach_add_(params, torch._foreach_mul(step, -lr / (1 - b1 ** t)))
            factors.append(factor), gnorms.append(gnorm), pnorms.append(pnorm), lrs.append(lr)
        factor, gnorm, pnorm = torch.cat(factors), torch.cat(gnorms), torch.cat(pnorms)
        return {'grad_norm': gnorm.norm(), 'clip_frac': (factor < 1).float().mean(),
                'lr': lrs[0], 'param_norm': pnorm.norm()}   # lr of the first group


def global_clip_factors(grads, params, clip: float):
    """One scale min(1, clip / |g|) for all of a group's tensors, |g| their global norm (no clip
    when clip is 0), repeated per tensor, plus the per-tensor norms, each (P,)."""
    gnorm = torch.stack(torch._foreach_norm(grads))
    pnorm = torch.stack(torch._foreach_norm(params))
    total = gnorm.norm()
    scale = (clip / total.clamp(min=1e-30)).clamp(max=1.0) if clip else torch.ones_like(total)
    return scale.expand_as(gnorm).clone(), gnorm, pnorm


def agc_factors(grads, params, clip: float, pmin: float):
    """Per-tensor scale 1 / max(1, |g| / (clip max(pmin, |p|))), plus the norms, each (P,)."""
    gnorm = torch.stack(torch._foreach_norm(grads))
    pnorm = torch.stack(torch._foreach_norm(params))
    factor = 1.0 / (gnorm / (clip * pnorm.clamp(min=pmin))).clamp(min=1.0)
    return factor, gnorm, pnorm
