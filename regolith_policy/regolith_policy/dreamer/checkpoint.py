"""safetensors checkpoints with the config, spaces and kind in the header, config.json beside them.

kind 'agent': the full training state (parameters, slow critic, return normalizer, optimizer);
kind 'policy': the inference-only export (encoder, RSSM posterior path, actor).
Every failure names the file and the mismatch: a missing file is FileNotFoundError, anything else
(not safetensors, another format, other model dimensions or spaces, missing tensors) CheckpointError.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

FORMAT = 'regolith-dreamerv3'
FORMAT_VERSION = '1'


class CheckpointError(ValueError):
    pass


def write_checkpoint(path, tensors: dict, policy, kind: str, extra: dict | None = None) -> Path:
    from safetensors.torch import save_file  # imported here: acting/benchmarks don't need it
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        'format': FORMAT, 'version': FORMAT_VERSION, 'kind': kind,
        'config': policy.config.to_json(),
        'obs_space': json.dumps({k: [list(s.shape), s.dtype] for k, s in policy.obs_space.items()}),
        'act_dim': str(policy.act_dim), 'extra': json.dumps(extra or {}),
        'torch': torch.__version__,
    }
    tensors = {k: v.detach().to('cpu', copy=True).contiguous() for k, v in tensors.items()}
    tmp = path.with_name(path.name + '.tmp')
    save_file(tensors, str(tmp), metadata=meta)
    os.replace(tmp, path)          # a crash mid-write never leaves a truncated checkpoint
    policy.config.save(path.parent / 'config.json')
    return path


def read_checkpoint(path) -> tuple[dict, dict]:
    from safetensors import safe_open
    from safetensors.torch import load_file
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'DreamerV3 checkpoint not found: {path}')
    try:
        with safe_open(str(path), 'pt') as f:
            meta = f.metadata() or {}
    except Exception as e:  # noqa: BLE001 - any parse failure means "not a checkpoint"
        raise CheckpointError(f'{path} is not a readable safetensors checkpoint: {e}') from e
    if meta.get('format') != FORMAT:
        raise CheckpointError(f"{path} is not a DreamerV3 checkpoint of this project "
                              f"(format={meta.get('format')!r}, expected {FORMAT!r})")
    if meta.get('version') != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint version {meta.get('version')!r}, this code "
                              f'reads version {FORMAT_VERSION!r}')
    return load_file(str(path)), meta


def check_compatible(path, meta: dict, policy) -> None:
    """Model dimensions, observation space and action size must match the running agent."""
    from .config import Config
    saved = Config.from_dict(json.loads(meta['config']))
    diffs = []
    mine, theirs = policy.config.model.__dict__, saved.model.__dict__
    for key in mine:
        if mine[key] != theirs.get(key):
            diffs.append(f'model.{key} is {theirs.get(key)!r} in the checkpoint, '
                         f'{mine[key]!r} here')
    space = {k: [list(s.shape), s.dtype] for k, s in policy.obs_space.items()}
    saved_space = json.loads(meta['obs_space'])
    for key in sorted(set(space) | set(saved_space)):
        if space.get(key) != saved_space.get(key):
            diffs.append(f'observation {key!r} is {saved_space.get(key)} in the checkpoint, '
                         f'{space.get(key)} here')
    if int(meta['act_dim']) != policy.act_dim:
        diffs.append(f"action size is {meta['act_dim']} in the checkpoint, {policy.act_dim} here")
    if saved.replay.context != policy.config.replay.context:
        diffs.append('replay.context differs')
    if diffs:
        raise CheckpointError(f'incompatible checkpoint {path}: ' + '; '.join(diffs))


def load_into(module: torch.nn.Module, state: dict, path, what: str) -> None:
    expected = module.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = [f'{k} {tuple(state[k].shape)} in the checkpoint, {tuple(v.shape)} here'
              for k, v in expected.items() if k in state and state[k].shape != v.shape]
    problems = []
    if missing:
        problems.append(f'missing {len(missing)} tensors ({", ".join(missing[:4])}...)')
    if unexpected:
        problems.append(f'unexpected {len(unexpected)} tensors ({", ".join(unexpected[:4])}...)')
    if shapes:
        problems.append('shape mismatch: ' + '; '.join(shapes[:4]))
    if problems:
        raise CheckpointError(f'incompatible checkpoint {path}: {what}: ' + '; '.join(problems))
    module.load_state_dict(state)
