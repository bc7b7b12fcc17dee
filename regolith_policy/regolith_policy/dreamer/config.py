"""One config for the DreamerV3 agent: a defaults block and size presets (their parameter counts:
agent.parameter_counts, which builds the agent on the meta device; this file stays torch-free).

The defaults are the current official DreamerV3 (danijar/dreamerv3, configs.yaml `defaults`), the
model dimensions of its 200M preset included. `make_config(preset, overrides)` applies a preset and
then dotted overrides ({'run.train_ratio': 512}); the result is saved as JSON next to every
checkpoint and `Config.from_dict` reads it back (unknown keys are an error, not silently dropped).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple


class Space(NamedTuple):
    """Per-environment shape and dtype of one observation key (no batch dimension)."""
    shape: tuple
    dtype: str  # numpy dtype name: 'float32', 'uint8', 'bool'


# --- defaults block ------------------------------------------------------------------------------

@dataclass
class ModelConfig:
    deter: int = 8192             # block-GRU state width
    hidden: int = 1024            # RSSM hidden width
    stoch: int = 32               # categorical latents
    classes: int = 64             # classes per latent
    blocks: int = 8               # GRU blocks
    units: int = 1024             # MLP width (encoder, decoder, heads)
    depth: int = 64               # CNN base channels; stage i has depth * mults[i]
    mults: tuple = (2, 3, 4, 4)
    kernel: int = 5
    enc_layers: int = 3
    dec_layers: int = 3
    rew_layers: int = 1
    con_layers: int = 1
    actor_layers: int = 3
    critic_layers: int = 3
    dec_bspace: int = 8           # block count of the image decoder's spatial projection
    bins: int = 255               # two-hot bins for reward and value
    unimix: float = 0.01
    norm_eps: float = 1e-4
    actor_outscale: float = 0.01
    head_outscale: float = 0.0    # reward and value output layers start at zero
    min_std: float = 0.1
    max_std: float = 1.0


@dataclass
class LossConfig:
    dyn: float = 1.0
    rep: float = 0.1
    free_nats: float = 1.0        # applied after summing the KL over the latents
    rec: float = 1.0
    rew: float = 1.0
    con: float = 1.0
    policy: float = 1.0
    value: float = 1.0
    repval: float = 0.3
    horizon: int = 333            # continue target (1 - terminal) * (1 - 1 / horizon)
    imag_length: int = 15
    lam: float = 0.95
    actent: float = 3e-4
    # Actor gradient for continuous actions: 'reinforce' (current official: -log pi(a) sg(adv)) or
    # 'backprop' (the 2023 agent behind the published DMC curves: -adv differentiated through the
    # imagined rollout, reward head and critic into the reparameterized actions; only the actor's
    # parameters take that gradient).
    actor_grad: str = 'reinforce'
    slowreg: float = 1.0
    slow_rate: float = 0.02       # slow critic EMA per update
    retnorm_decay: float = 0.99
    retnorm_limit: float = 1.0    # S = max(limit, EMA(P95 - P5))
    perclo: float = 5.0
    perchi: float = 95.0


@dataclass
class OptConfig:
    lr: float = 4e-5
    warmup: int = 1000
    agc: float = 0.3
    pmin: float = 1e-3
    beta1: float = 0.9            # momentum
    beta2: float = 0.999          # RMS
    eps: float = 1e-20
    # Per-part learning rates, 0 = lr (one rate, the current official). The 2023 agent behind the
    # official DMC curves used 1e-4 for the world model and 3e-5 for actor and critic (Adam).
    wm_lr: float = 0.0            # encoder, RSSM, decoder, reward and continue heads
    ac_lr: float = 0.0            # actor and critic
    # 'laprop' (AGC, then LaProp: the current official) or 'adam' (the 2023 agent's: no AGC, each of
    # world model, actor and critic clipped to a global gradient norm, then Adam; that agent used
    # eps 1e-8 and clip 1000 for the world model, eps 1e-5 and clip 100 for actor and critic).
    kind: str = 'laprop'
    wm_eps: float = 0.0           # 0 = eps
    ac_eps: float = 0.0           # 0 = eps (actor and critic)
    wm_clip: float = 0.0          # adam only: global-norm clip, 0 = none
    ac_clip: float = 0.0          # adam only: actor's and critic's each, 0 = none


@dataclass
class ReplayConfig:
    capacity: int = 2_500_000     # transitions over all envs (the paper's replay)
    online: bool = True           # every fresh sequence is sampled once first
    context: bool = True          # sequences carry one extra step whose stored latent seeds them
    image_dtype: str = 'uint8'    # float images in [0, 1] are stored quantized; 'float16' keeps them
    vector_dtype: str = 'float16'  # 11-bit mantissa: far finer than the symlog input needs
    latent_dtype: str = 'float16'  # stored deter: 'float16', or 'int8' (half the size, +-0.004)


@dataclass
class RunConfig:
    batch_size: int = 16
    batch_length: int = 64
    train_ratio: float = 256.0    # replayed steps per env step
    envs: int = 16
    train_start: int = 0          # env steps before the first update (at least one batch is needed)
    seed: int = 0
    device: str = 'auto'          # 'auto' takes CUDA when available
    amp: bool = True              # bf16 autocast, CUDA only (CPU stays fp32)
    compile: bool = False         # torch.compile the RSSM steps, CUDA only
    cuda_graph: bool = False      # capture the whole update and the policy step, CUDA only
    log_every: int = 1000         # env steps
    save_every: int = 50_000      # env steps; 0 disables periodic checkpoints
    save_replay: bool = False


@dataclass
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    opt: OptConfig = field(default_factory=OptConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    run: RunConfig = field(default_factory=RunConfig)
    preset: str = 'defaults'

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict) -> 'Config':
        sections = {f.name: f.type for f in dataclasses.fields(cls)}
        cfg = cls()
        for name, value in data.items():
            if name not in sections:
                raise KeyError(f'unknown config section {name!r}')
            if name == 'preset':
                cfg.preset = value
                continue
            section = getattr(cfg, name)
            for key, val in value.items():
                _set(section, key, val, f'{name}.{key}')
        return cfg

    @classmethod
    def load(cls, path: str | Path) -> 'Config':
        return cls.from_dict(json.loads(Path(path).read_text()))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json() + '\n')


def _set(section, key: str, value: Any, name: str) -> None:
    if not hasattr(section, key):
        raise KeyError(f'unknown config key {name!r}')
    old = getattr(section, key)
    if isinstance(old, tuple):
        value = tuple(value)
    elif isinstance(old, bool):
        value = bool(value)
    elif isinstance(old, int) and not isinstance(old, bool):
        value = int(value)
    elif isinstance(old, float):
        value = float(value)
    setattr(section, key, value)


# --- presets -------------------------------------------------------------------------------------

def _size(deter, hidden, classes, depth, units):
    return {'model.deter': deter, 'model.hidden': hidden, 'model.classes': classes,
            'model.depth': depth, 'model.units': units}


PRESETS: dict[str, dict] = {
    '1M': _size(512, 64, 4, 4, 64),
    '12M': _size(2048, 256, 16, 16, 256),
    '25M': _size(3072, 384, 24, 24, 384),
    '50M': _size(4096, 512, 32, 32, 512),
    '100M': _size(6144, 768, 48, 48, 768),
    '200M': _size(8192, 1024, 64, 64, 1024),
    # The paper's agents: the 100M dimensions with the excavation observations come to ~86M
    # parameters with 23 proprioceptive floats and ~130M with the CNN over two 128x128 depth maps
    # (see PAPER_SPACES and agent.parameter_counts).
    'paper_proprio': _size(6144, 768, 48, 48, 768),
    'paper_visual': _size(6144, 768, 48, 48, 768),
    # The 2023 agent behind the official DMC proprio curves, as far as this agent can express it
    # (danijar/dreamerv3 of early 2023, configs.yaml defaults + dmc_proprio): GRU 512, 32 x 32
    # latents, RSSM hidden 512, encoder and decoder 5 x 1024, heads 2 layers (of 1024 here: one MLP
    # width serves all; 512 there), dyn 0.5, the backprop actor at outscale 1, no replay value loss,
    # no replayed latents, uniform replay, Adam (1e-4 / eps 1e-8 / clip 1000 world model; 3e-5 /
    # 1e-5 / 100 actor and critic) without warmup. Still unlike it: RMSNorm (LayerNorm there),
    # the block GRU's input layers, the initializers.
    'dmc2023': {
        'model.deter': 512, 'model.blocks': 1, 'model.hidden': 512, 'model.classes': 32,
        'model.units': 1024, 'model.enc_layers': 5, 'model.dec_layers': 5, 'model.rew_layers': 2,
        'model.con_layers': 2, 'model.actor_layers': 2, 'model.critic_layers': 2,
        'model.actor_outscale': 1.0,
        'loss.dyn': 0.5, 'loss.actor_grad': 'backprop', 'loss.repval': 0.0,
        'replay.context': False, 'replay.online': False,
        'opt.kind': 'adam', 'opt.warmup': 0, 'opt.wm_lr': 1e-4, 'opt.ac_lr': 3e-5,
        'opt.wm_eps': 1e-8, 'opt.ac_eps': 1e-5, 'opt.wm_clip': 1000.0, 'opt.ac_clip': 100.0,
    },
    # Runs on CPU in seconds; learns the toy tasks of the tests.
    'debug': {
        'model.deter': 128, 'model.hidden': 64, 'model.stoch': 8, 'model.classes': 8,
        'model.blocks': 4, 'model.units': 64, 'model.depth': 4, 'model.enc_layers': 2,
        'model.dec_layers': 2, 'model.actor_layers': 2, 'model.critic_layers': 2,
        'opt.lr': 1e-3, 'opt.warmup': 0, 'replay.capacity': 100_000,
        'run.batch_size': 8, 'run.batch_length': 16, 'run.train_ratio': 32.0, 'run.envs': 4,
        'run.log_every': 200, 'run.save_every': 0,
    },
}

# Observation and action spaces of the excavation agents (see shared/reference/excavation-task.md):
# 'proprio' = normalized joint positions (7), joint torques (7), tool position + 6D rotation (9)
# (regolith_contract.observation.proprio_observation); the visual agent adds two 128x128 depth maps.
# Actions: 'adaptive' mode, 18-D.
PROPRIO_SPACE = {'proprio': Space((23,), 'float32')}
VISUAL_SPACE = PROPRIO_SPACE | {'depth0': Space((128, 128, 1), 'uint8'),
                                'depth1': Space((128, 128, 1), 'uint8')}
PAPER_SPACES = {'paper_proprio': (PROPRIO_SPACE, 18), 'paper_visual': (VISUAL_SPACE, 18)}


def make_config(preset: str = 'defaults', overrides: dict | None = None, **kw) -> Config:
    """Defaults, then the preset, then dotted overrides ({'opt.lr': 1e-4} or opt__lr=1e-4)."""
    if preset != 'defaults' and preset not in PRESETS:
        raise KeyError(f'unknown preset {preset!r}; choose from {["defaults", *PRESETS]}')
    cfg = Config(preset=preset)
    items = dict(PRESETS.get(preset, {}))
    items.update(overrides or {})
    items.update({k.replace('__', '.'): v for k, v in kw.items()})
    for dotted, value in items.items():
        section, _, key = dotted.partition('.')
        if not hasattr(cfg, section) or section == 'preset':
            raise KeyError(f'unknown config section in {dotted!r}')
        _set(getattr(cfg, section), key, value, dotted)
    return cfg
