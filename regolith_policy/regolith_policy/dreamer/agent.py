"""DreamerV3 agent: world model, REINFORCE actor and two-hot critic trained by one optimizer, and
the explicit-state policy used to act.

    policy(carry, obs, mode) -> (carry, action, out)   acting; carry = {deter, stoch, action}
    train(batch) -> metrics                            one update on a replay batch

World model: KL dyn 1.0 * KL(sg(post) || prior) + rep 0.1 * KL(post || sg(prior)), each summed over
the latents then max(., 1 free nat); reconstruction (symlog MSE for vectors, MSE of sigmoid
images), two-hot reward, Bernoulli continue with target (1 - terminal)(1 - 1/horizon).
Behaviour: imagine H = 15 steps from every posterior state of the batch; lambda-returns (0.95)
with the reward indexed on arrival and the continue probabilities as discounts; actor loss
-w (log pi(a) sg((R - V) / max(1, S)) + 3e-4 H[pi]) with S the EMA(0.99) of P95 - P5 of R; critic
two-hot loss toward R plus toward the slow critic (EMA 0.02), and the replay value loss (0.3) on
real sequences bootstrapped from the imagination returns.
Shapes follow the legend in `dreamer/__init__.py`.
"""

from __future__ import annotations

import copy
import json
import math
import warnings
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import Config, Space
from .distributions import Bernoulli, BoundedNormal, TwoHot, symlog, symlog_mse, twohot_bins
from .networks import MLP, ConvDecoder, ConvEncoder, Linear
from .optim import LaProp
from .rssm import RSSM

# Profiler ranges of an update's phases (bench_dreamer --parts profile sums the kernels in each);
# a range costs about a microsecond when no profiler runs. On CUDA the backward pass runs in the
# autograd engine's thread, outside these ranges: the profile reports it as what the ranges leave.
UPDATE_PHASES = ('update/world_model', 'update/imagine', 'update/actor_critic', 'update/backward',
                 'update/optimizer')
phase = torch.profiler.record_function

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


class PolicyNet(nn.Module):
    """The deployable part: encoder, RSSM (posterior path; the prior only when training) and actor."""

    def __init__(self, space: dict[str, Space], act_dim: int, cfg, prior: bool = True):
        super().__init__()
        self.enc = Encoder(space, cfg)
        self.dyn = RSSM(cfg, self.enc.out_dim, act_dim, prior=prior)
        self.actor = Actor(self.dyn.feat_dim, act_dim, cfg)

    def step(self, carry: dict, obs: dict, sample: bool):
        """carry {deter (B, D), stoch (B, S, C), action (B, A)}, obs (B, ...) -> new carry."""
        B = obs['is_first'].shape[0]
        embed = self.enc(obs, (B,))
        deter, stoch, _ = self.dyn.obs_step_fn(carry['deter'], carry['stoch'], carry['action'],
                                               embed, obs['is_first'])
        dist = self.actor(RSSM.feat(deter, stoch))
        action = (dist.sample() if sample else dist.mode()).clamp(-1.0, 1.0)
        return {'deter': deter, 'stoch': stoch.detach(), 'action': action}


class _StepModule(nn.Module):
    """Policy._policy_step over flat tensors (deter, stoch, action, *obs in `keys` order, is_first),
    the form torch.jit.trace takes; it holds the policy's net, so the trace uses its weights."""

    def __init__(self, policy: 'Policy', keys: tuple, sample: bool):
        super().__init__()
        self.net = policy.net
        self.step_fn, self.keys, self.sample = policy._policy_step, keys, sample

    def forward(self, deter, stoch, action, *rest):
        obs = dict(zip(self.keys, rest[:-1]), is_first=rest[-1])
        new = self.step_fn({'deter': deter, 'stoch': stoch, 'action': action}, obs, self.sample)
        return new['deter'], new['stoch'], new['action'], new['packed']


class ReturnNorm(nn.Module):
    """S = max(limit, EMA of P95(R) - P5(R)); the EMA starts at 0 without debiasing (official)."""

    def __init__(self, decay=0.99, limit=1.0, lo=5.0, hi=95.0):
        super().__init__()
        self.decay, self.limit, self.q = decay, limit, (lo / 100, hi / 100)
        self.register_buffer('lo', torch.zeros(()))
        self.register_buffer('hi', torch.zeros(()))

    def update(self, ret: torch.Tensor) -> torch.Tensor:
        lo, hi = percentiles(ret.detach().float().flatten(), self.q)
        self.lo.lerp_(lo, 1 - self.decay)
        self.hi.lerp_(hi, 1 - self.decay)
        return self.scale()

    def scale(self) -> torch.Tensor:
        return (self.hi - self.lo).clamp(min=self.limit)


def percentiles(x: torch.Tensor, qs) -> list[torch.Tensor]:
    """Linear-interpolated percentiles (numpy's default) via one sort; index math on the host
    only depends on the size, so it is CUDA-graph safe."""
    xs = x.sort().values
    n = xs.numel()
    out = []
    for q in qs:
        pos = q * (n - 1)
        i = int(math.floor(pos))
        j = min(i + 1, n - 1)
        out.append(xs[i] + (pos - i) * (xs[j] - xs[i]))
    return out


def lambda_return(last, term, rew, boot, disc: float, lam: float):
    """lambda-returns (B, L) from (B, L + 1) inputs indexed by arrival: rew[:, t + 1], term and
    last belong to the step arrived at. Recursion (official):
        R_t = r_{t+1} + g_{t+1} ((1 - l_{t+1}) boot_{t+1} + l_{t+1} R_{t+1}),  R_L = boot_L
    with g = disc (1 - term), l = lam (1 - last); `last` cuts the recursion at episode ends."""
    live = (1.0 - term[:, 1:].float()) * disc
    cont = (1.0 - last[:, 1:].float()) * lam
    interm = rew[:, 1:] + (1.0 - cont) * live * boot[:, 1:]
    rets = [boot[:, -1]]
    for t in reversed(range(live.shape[1])):
        rets.append(interm[:, t] + live[:, t] * cont[:, t] * rets[-1])
    return torch.stack(rets[:0:-1], 1)


# --- acting --------------------------------------------------------------------------------------

def resolve_device(device) -> torch.device:
    if device is None or device == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    return torch.device(device)


class Policy:
    """Acting with explicit state: `carry = initial(B)`, then per step
    `carry, action, out = policy(carry, obs, mode)`. obs holds (B, ...) arrays of the observation
    keys plus `is_first` (B,) (where True the carry is reset); action is (B, A) float32 in [-1, 1];
    out holds the latent to store in replay ('deter' (B, D) float16, 'stoch' (B, S) uint8).
    mode 'train' samples the policy; 'eval' takes its mean."""

    def __init__(self, obs_space: dict, act_dim: int, config: Config, device=None,
                 prior: bool = True):
        self.config = config
        self.obs_space = agent_space(obs_space)
        self.act_dim = int(act_dim)
        self.device = resolve_device(device if device is not None else config.run.device)
        self.net = self._build(lambda: PolicyNet(self.obs_space, self.act_dim, config.model,
                                                 prior=prior), 0)
        self.cuda = self.device.type == 'cuda'
        self.amp = self.cuda and config.run.amp
        self.low_precision = False    # see to_low_precision()
        self.int8_weights = 0
        self._cpu_bf16 = False
        self._graphs: dict = {}
        if self.cuda and config.run.compile:
            self.net.dyn.compile(dynamic=False)

    def _build(self, make, offset: int):
        """Initialize on CPU from the config seed (same weights on CPU and CUDA, the global RNG
        untouched), then move; on 'meta' nothing is allocated (parameter counting)."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config.run.seed + offset)
            with torch.device('meta' if self.device.type == 'meta' else 'cpu'):
                module = make()
        return module.to(self.device)

    def autocast(self, graph: bool = False):
        if self._cpu_bf16:
            return torch.autocast('cpu', dtype=torch.bfloat16)
        if not self.amp:
            return nullcontext()
        return torch.autocast('cuda', dtype=torch.bfloat16, cache_enabled=not graph)

    def to_low_precision(self) -> int:
        """For acting on a CPU: the large linear layers get int8 weights (dreamer/int8.py), and
        where the CPU computes bf16 natively the step runs under bf16 autocast (the convolutions of
        a visual encoder, where oneDNN has bf16 kernels; the precision CUDA acting has with `amp`).
        A batch-1 step streams every weight once, so its time follows the weights' bytes. Returns
        the weights converted; only for acting (an Agent trains in float32)."""
        from .int8 import quantize_int8_
        if self.device.type != 'cpu':
            raise ValueError(f'low precision is for acting on a CPU; this policy is on {self.device}')
        converted = quantize_int8_(self.net)
        # bf16 pays for convolutions only: under CPU autocast the remaining small float32 linear
        # layers would have their weights cast at every call
        has_conv = any(isinstance(m, nn.Conv2d) for m in self.net.modules())
        self._cpu_bf16 = bool(has_conv and torch.backends.mkldnn.is_available()
                              and torch.ops.mkldnn._is_mkldnn_bf16_supported())
        self.int8_weights = converted
        self.low_precision = bool(converted or self._cpu_bf16)   # a small net may have nothing to convert
        self._graphs = {k: v for k, v in self._graphs.items() if k[0] != 'trace'}   # traced with old layers
        return converted

    def initial(self, batch_size: int) -> dict:
        carry = self.net.dyn.initial(batch_size, self.device)
        carry['action'] = torch.zeros(batch_size, self.act_dim, device=self.device)
        return carry

    def obs_to_tensors(self, obs: dict) -> dict:
        out = {}
        for key in (*self.obs_space, 'is_first'):
            if key not in obs:
                raise KeyError(f'observation is missing key {key!r}')
            x = obs[key]
            x = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
            out[key] = x.to(self.device, non_blocking=True)
        out['is_first'] = out['is_first'].bool().reshape(-1)
        return out

    @torch.inference_mode()
    def policy(self, carry: dict, obs: dict, mode: str = 'train'):
        if mode not in ('train', 'eval'):
            raise ValueError(f"mode must be 'train' or 'eval', not {mode!r}")
        obs_t = self.obs_to_tensors(obs)
        if self.cuda and self.config.run.cuda_graph:
            key = ('policy', mode, obs_t['is_first'].shape[0])
            if key not in self._graphs:
                self._graphs[key] = GraphedFunction(
                    lambda c, o, s=(mode == 'train'): self._policy_step(c, o, s, graph=True))
            new = {k: v.clone() for k, v in self._graphs[key](carry, obs_t).items()}
        elif self.low_precision:
            new = self._traced_step(carry, obs_t, mode)
        else:
            new = self._policy_step(carry, obs_t, mode == 'train')
        packed = new.pop('packed').cpu().numpy()          # one device-to-host copy per step
        A, D = self.act_dim, self.net.dyn.deter
        action = packed[:, :A]
        out = {'deter': packed[:, A:A + D].astype(np.float16),
               'stoch': packed[:, A + D:].astype(np.uint8)}
        return new, action, out

    def _policy_step(self, carry, obs, sample, graph=False):
        with self.autocast(graph):
            new = self.net.step(carry, obs, sample)
        new = {k: v.float() for k, v in new.items()}
        index = new['stoch'].argmax(-1).float()                                       # (B, S)
        new['packed'] = torch.cat([new['action'], new['deter'], index], -1)   # (B, A + D + S)
        return new

    def _traced_step(self, carry, obs, mode):
        """The low-precision CPU step replayed from a TorchScript trace (one per mode and input
        shapes and dtypes): its ~500 small operations run without Python in between; at batch 1,
        paper_proprio 1.3-1.4x and paper_visual 1.1-1.3x faster than eagerly (`trace_ab` in
        benchmarks/results/dreamer_cpu_epyc_avx512.json). The weights are fixed once converted, so
        a trace stays valid; it records the same operations, random draws included. Where tracing
        or a replay fails, this layout acts eagerly from then on, with a warning."""
        keys = tuple(self.obs_space)
        inputs = (carry['deter'], carry['stoch'], carry['action'], *(obs[k] for k in keys), obs['is_first'])
        key = ('trace', mode, tuple((t.dtype, tuple(t.shape)) for t in inputs))
        if key not in self._graphs:
            self._graphs[key] = self._trace(_StepModule(self, keys, mode == 'train'), inputs)
        if self._graphs[key] is not None:
            try:
                deter, stoch, action, packed = self._graphs[key](*inputs)
                return {'deter': deter, 'stoch': stoch, 'action': action, 'packed': packed}
            except RuntimeError as e:   # e.g. TorchScript's optimizing second run
                warnings.warn(f'low-precision policy: its traced step failed, acting eagerly ({e})', RuntimeWarning)
                self._graphs[key] = None
        return self._policy_step(carry, obs, mode == 'train')

    @staticmethod
    def _trace(module: nn.Module, inputs: tuple):
        """torch.jit.trace of the step, or None (with a warning) where it fails or where the
        tracer warns: its warnings mean Python control flow on tensor values, which a trace would
        freeze at the first call's values (the step has none today). torch 2.13 marks torch.jit
        deprecated, as it does the eager quantization API of the int8 layers; the project pins it."""
        try:
            with warnings.catch_warnings(record=True) as caught, torch.random.fork_rng(devices=[]):
                warnings.simplefilter('always', torch.jit.TracerWarning)
                traced = torch.jit.trace(module, inputs, check_trace=False)   # runs the step: draws forked
            frozen = [str(w.message) for w in caught if issubclass(w.category, torch.jit.TracerWarning)]
            if frozen:
                raise RuntimeError(f'the tracer warned: {frozen[0]}')
            return traced
        except (RuntimeError, AttributeError, TypeError) as e:
            warnings.warn(f'low-precision policy: tracing its step failed, acting eagerly ({e})', RuntimeWarning)
            return None

    def parameter_counts(self) -> dict[str, int]:
        n = lambda m: sum(p.numel() for p in m.parameters())
        dyn = self.net.dyn
        prior = n(dyn.prior_blocks) + n(dyn.prior_logits) if dyn.has_prior else 0
        return {'encoder': n(self.net.enc), 'rssm': n(dyn) - prior, 'prior': prior,
                'actor': n(self.net.actor), 'inference': n(self.net) - prior}

    def export_state(self) -> dict[str, torch.Tensor]:
        return {f'net.{k}': v for k, v in self.net.state_dict().items()
                if not k.startswith(('dyn.prior_blocks', 'dyn.prior_logits'))}


def load_policy(path: str | Path, device=None, cuda_graph: bool | None = None,
                compile: bool | None = None, low_precision: bool = False) -> Policy:
    """Load an inference-only export (or a full checkpoint) as a Policy without the world model's
    training parts (decoder, reward/continue heads, critic, prior). `low_precision`: on a CPU,
    act with int8 weights (Policy.to_low_precision); ignored on CUDA, which has bf16 autocast.
    Raises FileNotFoundError or CheckpointError naming the file and what is wrong."""
    from .checkpoint import load_into, read_checkpoint
    tensors, meta = read_checkpoint(path)
    config = Config.from_dict(json.loads(meta['config']))
    if cuda_graph is not None:
        config.run.cuda_graph = bool(cuda_graph)
    if compile is not None:
        config.run.compile = bool(compile)
    space = {k: Space(tuple(v[0]), v[1]) for k, v in json.loads(meta['obs_space']).items()}
    policy = Policy(space, int(meta['act_dim']), config, device=device, prior=False)
    state = {k[4:]: v for k, v in tensors.items() if k.startswith('net.')
             and not k.startswith(('net.dyn.prior_blocks', 'net.dyn.prior_logits'))}
    load_into(policy.net, state, path, 'policy network')
    policy.net.eval()
    if low_precision and policy.device.type == 'cpu':
        policy.to_low_precision()
    return policy


# --- training ------------------------------------------------------------------------------------

class Agent(Policy):
    """Policy plus world model, critic, slow critic, return normalizer and the optimizer."""

    def __init__(self, obs_space: dict, act_dim: int, config: Config, device=None):
        super().__init__(obs_space, act_dim, config, device, prior=True)
        if config.loss.actor_grad not in ('reinforce', 'backprop'):
            raise ValueError(f"loss.actor_grad must be 'reinforce' or 'backprop', not {config.loss.actor_grad!r}")
        m = config.model
        feat = self.net.dyn.feat_dim
        L = config.loss
        heads = self._build(lambda: nn.ModuleDict({
            'dec': Decoder(self.obs_space, feat, m), 'rew': TwoHotHead(feat, m, m.rew_layers),
            'con': ContinueHead(feat, m), 'critic': TwoHotHead(feat, m, m.critic_layers),
            'retnorm': ReturnNorm(L.retnorm_decay, L.retnorm_limit, L.perclo, L.perchi)}), 1)
        self.dec, self.rew, self.con = heads['dec'], heads['rew'], heads['con']
        self.critic, self.retnorm = heads['critic'], heads['retnorm']
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.modules = nn.ModuleDict({'net': self.net, 'dec': self.dec, 'rew': self.rew,
                                      'con': self.con, 'critic': self.critic})
        self.opt = None
        if self.device.type != 'meta':
            o = config.opt
            actor_critic = [*self.net.actor.parameters(), *self.critic.parameters()]
            ids = {id(p) for p in actor_critic}
            world_model = [p for p in self.modules.parameters() if id(p) not in ids]
            groups = [{'params': world_model, 'lr': o.wm_lr or o.lr},
                      {'params': actor_critic, 'lr': o.ac_lr or o.lr}]
            self.opt = LaProp(groups, o.lr, o.warmup, o.agc, o.pmin, o.beta1, o.beta2, o.eps)
        self._metric_names: list[str] | None = None

    def parameter_counts(self) -> dict[str, int]:
        n = lambda m: sum(p.numel() for p in m.parameters())
        counts = super().parameter_counts()
        counts.update({'decoder': n(self.dec), 'reward': n(self.rew), 'continue': n(self.con),
                       'critic': n(self.critic)})
        counts['world_model'] = (counts['encoder'] + counts['rssm'] + counts['prior']
                                 + counts['decoder'] + counts['reward'] + counts['continue'])
        counts['total'] = n(self.modules)   # the slow critic is a copy, not trained
        return counts

    # --- update ----------------------------------------------------------------------------------

    def train(self, batch: dict, replay=None) -> dict[str, float]:
        """One update on a replay batch (see Replay.sample). Returns float metrics. If `replay` is
        given, the refreshed posterior latents are written back to it (replay context)."""
        data = {k: torch.as_tensor(v).to(self.device, non_blocking=True)
                for k, v in batch.items() if k != 'index'}
        if self.cuda and self.config.run.cuda_graph:
            if 'train' not in self._graphs:
                self._graphs['train'] = GraphedFunction(lambda d: self._update(d, graph=True))
            outs = self._graphs['train'](data)
        else:
            outs = self._update(data)
        values = outs['metrics'].tolist()          # the one host sync of an update
        if replay is not None and 'index' in batch:
            replay.write_latents(batch['index'], outs['deter'].cpu().numpy(),
                                 outs['stoch'].cpu().numpy())
        return dict(zip(self._metric_names, values))

    def _update(self, data: dict, graph: bool = False) -> dict:
        self.opt.zero_grad(set_to_none=True)
        with self.autocast(graph):
            loss, actor_loss, metrics, latents = self.loss(data)
        with phase('update/backward'):
            loss.backward()
            if actor_loss is not None:   # backprop actor: its gradient reaches the actor alone
                actor_loss.backward(inputs=list(self.net.actor.parameters()))
        with phase('update/optimizer'):
            metrics.update({f'opt/{k}': v for k, v in self.opt.step().items()})
            with torch.no_grad():  # slow critic: EMA of the critic, once per update
                torch._foreach_lerp_(list(self.slow_critic.parameters()),
                                     list(self.critic.parameters()), self.config.loss.slow_rate)
        if self._metric_names is None:
            self._metric_names = list(metrics)
        stacked = torch.stack([metrics[k].detach().float().reshape(()) for k in self._metric_names])
        return {'metrics': stacked, **latents}

    def loss(self, data: dict):
        """Total loss, the backprop actor's loss (None for REINFORCE, whose policy loss is in the
        total), metrics (device tensors) and the refreshed latents for replay."""
        cfg, L = self.config, self.config.loss
        dyn = self.net.dyn
        if cfg.replay.context:
            # Step 0 only seeds the sequence: its stored latent is the state before step 1, its
            # action is the previous action of step 1.
            obs = {k: data[k][:, 1:] for k in (*self.obs_space, *FLAGS)}
            prev_action = data['action'][:, :-1].float()
            state = {'deter': data['deter0'].float(),
                     'stoch': F.one_hot(data['stoch0'].long(), dyn.classes).float()}
        else:
            obs = {k: data[k] for k in (*self.obs_space, *FLAGS)}
            act = data['action'].float()
            prev_action = torch.cat([torch.zeros_like(act[:, :1]), act[:, :-1]], 1)
            state = dyn.initial(act.shape[0], self.device)
        is_first, is_last = obs['is_first'].bool(), obs['is_last'].bool()
        is_terminal, reward = obs['is_terminal'].bool(), obs['reward'].float()
        B, T = is_first.shape
        losses, metrics = {}, {}

        # World model.
        with phase('update/world_model'):
            embed = self.net.enc(obs, (B, T))                                            # (B, T, E)
            post = dyn.observe(state, embed, prev_action, is_first)
            prior_logits = dyn.prior(post['deter'])                                   # (B, T, S, C)
            losses['dyn'], losses['rep'], mets = dyn.kl_losses(post['logits'], prior_logits,
                                                               L.free_nats)
            metrics.update({f'wm/{k}': v for k, v in mets.items()})
            feat = RSSM.feat(post['deter'], post['stoch'])                                # (B, T, F)
            rec = self.dec.loss(feat, obs)
            metrics.update({f'loss/rec/{k}': v.mean() for k, v in rec.items()})
            losses['rec'] = sum(rec.values())
            rew_dist = self.rew(feat)
            losses['rew'] = rew_dist.loss(reward)
            con_target = (~is_terminal).float() * (1.0 - 1.0 / L.horizon)
            losses['con'] = self.con(feat).loss(con_target)

        # Imagination from all B * T posterior states (no gradient into the world model). The
        # backprop actor (2023) keeps the rollout's graph: its actions are reparameterized samples
        # of an actor that sees sg(feat), so the return's gradient reaches the actor through them.
        N, H = B * T, L.imag_length
        backprop = L.actor_grad == 'backprop'
        start = {'deter': post['deter'].detach().reshape(N, -1),
                 'stoch': post['stoch'].detach().reshape(N, dyn.stoch, dyn.classes)}
        with phase('update/imagine'), nullcontext() if backprop else torch.no_grad():
            traj, actions = dyn.imagine(start, lambda f: self.net.actor(f.detach()).sample(), H)
            img_feat = RSSM.feat(traj['deter'], traj['stoch'])                      # (N, H+1, F)
            img_rew = self.rew(img_feat).pred()                                       # (N, H+1)
            img_con = self.con(img_feat).prob().detach()        # discounts carry no gradient
            with torch.no_grad():
                slow_val = self.slow_critic(img_feat).pred()
        with phase('update/actor_critic'):
            feat_sg = img_feat.detach()
            critic = self.critic(feat_sg)
            val = critic.pred().detach()
            # backprop: the critic's bootstrap values keep their gradient toward the states
            path_val = self.critic(img_feat).pred() if backprop else val
            ret = lambda_return(torch.zeros_like(img_con), 1.0 - img_con, img_rew, path_val, 1.0, L.lam)
            weight = torch.cumprod(img_con, 1)                      # (N, H+1) probability to be alive
            scale = self.retnorm.update(ret)
            adv = (ret - path_val[:, :-1]) / scale                                           # (N, H)
            pi = self.net.actor(feat_sg[:, :-1])
            ent = pi.entropy()
            actor_loss = None
            if backprop:
                actor_loss = (weight[:, :-1] * -(adv + L.actent * ent)).mean() * L.policy
                losses['policy'] = weight[:, :-1] * -(adv.detach() + L.actent * ent.detach())
            else:
                logp = pi.log_prob(actions[:, :-1].detach())
                losses['policy'] = weight[:, :-1] * -(logp * adv.detach() + L.actent * ent)
            ret = ret.detach()
            value_dist = TwoHot(critic.logits[:, :-1], critic.bins)
            losses['value'] = weight[:, :-1] * (value_dist.loss(ret)
                                                + L.slowreg * value_dist.loss(slow_val[:, :-1]))

            # Replay value loss on the real sequence, bootstrapped from the imagination returns.
            boot = ret[:, 0].reshape(B, T)
            rv = self.critic(feat)
            with torch.no_grad():
                slow_rv = self.slow_critic(feat).pred()
            rret = lambda_return(is_last, is_terminal, reward, boot, 1.0 - 1.0 / L.horizon, L.lam)
            rv_dist = TwoHot(rv.logits[:, :-1], rv.bins)
            losses['repval'] = (~is_last[:, :-1]).float() * (
                rv_dist.loss(rret) + L.slowreg * rv_dist.loss(slow_rv[:, :-1]))

        scales = {'dyn': L.dyn, 'rep': L.rep, 'rec': L.rec, 'rew': L.rew, 'con': L.con,
                  'policy': L.policy, 'value': L.value, 'repval': L.repval}
        # the backprop actor's loss is in `actor_loss`; its entry here is for the metrics only
        loss = sum(scales[k] * v.mean() for k, v in losses.items() if not (backprop and k == 'policy'))
        metrics.update({f'loss/{k}': v.mean() for k, v in losses.items()})
        metrics.update({
            'loss/total': loss, 'ac/ret': ret.mean(), 'ac/ret_scale': scale, 'ac/adv': adv.mean(),
            'ac/adv_std': adv.std(), 'ac/val': val.mean(), 'ac/rew': img_rew.mean(),
            'ac/con': img_con.mean(), 'ac/weight': weight.mean(), 'ac/entropy': ent.mean(),
            'ac/action_std': pi.std.mean(), 'wm/rew_pred': rew_dist.pred().detach().mean(),
        })
        latents = {'deter': post['deter'].detach().half(),                        # (B, T, D)
                   'stoch': post['stoch'].detach().argmax(-1).to(torch.uint8)}     # (B, T, S)
        return loss, actor_loss, metrics, latents

    # --- checkpoints -----------------------------------------------------------------------------

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """Everything a resume needs: parameters, slow critic, normalizer, optimizer state."""
        out = {f'{name}.{k}': v for name, mod in self.modules.items()
               for k, v in mod.state_dict().items()}
        out.update({f'slow_critic.{k}': v for k, v in self.slow_critic.state_dict().items()})
        out.update({f'retnorm.{k}': v for k, v in self.retnorm.state_dict().items()})
        names = {p: n for n, p in self.modules.named_parameters()}
        for p, st in self.opt.state.items():
            out[f'opt.nu.{names[p]}'] = st['nu']
            out[f'opt.mu.{names[p]}'] = st['mu']
        out['opt.count'] = self.opt.count
        return out

    def load_state_tensors(self, tensors: dict, path, optimizer: bool = True) -> None:
        from .checkpoint import load_into
        for name, mod in self.modules.items():
            load_into(mod, _strip(tensors, name + '.'), path, name)
        load_into(self.slow_critic, _strip(tensors, 'slow_critic.'), path, 'slow critic')
        load_into(self.retnorm, _strip(tensors, 'retnorm.'), path, 'return normalizer')
        if optimizer:
            names = {p: n for n, p in self.modules.named_parameters()}
            with torch.no_grad():
                for p, st in self.opt.state.items():
                    for slot in ('nu', 'mu'):
                        key = f'opt.{slot}.{names[p]}'
                        if key not in tensors:
                            raise _incompatible(path, f'optimizer state {key} missing')
                        st[slot].copy_(tensors[key])
                self.opt.count.copy_(tensors['opt.count'])

    def save(self, path: str | Path, extra: dict | None = None) -> Path:
        """safetensors checkpoint of the full training state, config.json beside it."""
        from .checkpoint import write_checkpoint
        return write_checkpoint(path, self.state_tensors(), self, 'agent', extra)

    def export_policy(self, path: str | Path) -> Path:
        """Inference-only export: encoder, RSSM posterior path and actor (see load_policy)."""
        from .checkpoint import write_checkpoint
        return write_checkpoint(path, self.export_state(), self, 'policy')

    def load(self, path: str | Path, optimizer: bool = True) -> dict:
        """Load a checkpoint written by `save` into this agent; returns its `extra` metadata.
        Raises FileNotFoundError or CheckpointError naming the file and the mismatch."""
        from .checkpoint import check_compatible, read_checkpoint
        tensors, meta = read_checkpoint(path)
        if meta.get('kind') != 'agent':
            raise _incompatible(path, f"it is an inference-only export (kind={meta.get('kind')!r})"
                                      '; load it with load_policy() or save a full checkpoint')
        check_compatible(path, meta, self)
        self.load_state_tensors(tensors, path, optimizer)
        return json.loads(meta.get('extra', '{}'))


def _strip(tensors: dict, prefix: str) -> dict:
    return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}


def _incompatible(path, why: str):
    from .checkpoint import CheckpointError
    return CheckpointError(f'incompatible checkpoint {path}: {why}')


# --- CUDA graphs ---------------------------------------------------------------------------------

class GraphedFunction:
    """Runs fn(*args) (dicts of CUDA tensors in and out) eagerly `warmup` times on a side stream,
    then captures it into a CUDA graph and replays it with the inputs copied into static buffers.
    Outputs are static buffers overwritten by the next call: copy what you keep. Each warm-up call
    is a real call (for the update: a real optimizer step)."""

    def __init__(self, fn, warmup: int = 3):
        self.fn, self.warmup, self.calls = fn, warmup, 0
        self.graph = None

    def __call__(self, *args):
        if self.graph is None and self.calls < self.warmup:
            self.calls += 1
            stream = torch.cuda.Stream()
            stream.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(stream):
                out = self.fn(*args)
            torch.cuda.current_stream().wait_stream(stream)
            return out
        if self.graph is None:
            self.static_in = [{k: v.clone() for k, v in a.items()} for a in args]
            self.graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(self.graph):
                self.static_out = self.fn(*self.static_in)
        for static, a in zip(self.static_in, args):
            for k, v in a.items():
                static[k].copy_(v, non_blocking=True)
        self.graph.replay()
        return self.static_out
