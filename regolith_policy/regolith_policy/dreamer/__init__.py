"""DreamerV3 (the current official version) in PyTorch: ROS-free, CPU and CUDA.

    config.py         one Config (defaults, size presets 1M..200M, paper_proprio/visual, debug)
    networks.py       RMSNorm, fan-in truncated-normal init, (block-)linear, MLP, CNN enc/dec
    distributions.py  symlog, two-hot, unimix categorical, bounded normal, Bernoulli
    rssm.py           block-GRU RSSM with 32 categorical latents
    models.py         encoder, decoder, reward / continue / critic heads, actor; the modelled keys
    policy.py         the deployed policy: policy(carry, obs, mode); CUDA graph, compile, int8 acting
    agent.py          Policy plus world model, critic, losses and train(batch); parameter counts
    optim.py          AGC + LaProp with warmup
    replay.py         uniform + online replay with replay context and latent write-back
    checkpoint.py     safetensors checkpoints and the inference-only export
    trainer.py        env loop at a train ratio, logs, plot, resume

Shape legend used in comments throughout:
    B batch (envs when acting, sequences when training)   T time steps of a training sequence
    L = T + 1 with the replay-context step                  H imagination horizon (15)
    N = B * T imagination starts                            E encoder embedding width
    D deter width      S stochastic latents (32)      C classes per latent      A action size
    F = D + S * C model features      K two-hot bins (255)      U MLP units
"""

from .agent import Agent, lambda_return, parameter_counts
from .checkpoint import CheckpointError
from .config import PAPER_SPACES, PRESETS, PROPRIO_SPACE, VISUAL_SPACE, Config, Space, make_config
from .policy import Policy, load_policy
from .replay import Replay, memory_report
from .trainer import Trainer, evaluate, plot_curve

__all__ = ['Agent', 'CheckpointError', 'Config', 'PAPER_SPACES', 'PRESETS', 'PROPRIO_SPACE',
           'Policy', 'Replay', 'Space', 'Trainer', 'VISUAL_SPACE', 'evaluate', 'lambda_return',
           'load_policy', 'make_config', 'memory_report', 'parameter_counts', 'plot_curve']
