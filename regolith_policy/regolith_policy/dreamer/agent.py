"""DreamerV3 agent: world model, REINFORCE actor and two-hot critic trained by one optimizer, on top of
the deployed policy (policy.py), which it extends.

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
from contextlib import nullcontext
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import PAPER_SPACES, PRESETS, Config, make_config
from .distributions import TwoHot
from .models import FLAGS, ContinueHead, Decoder, TwoHotHead
from .optim import LaProp
from .policy import GraphedFunction, Policy
from .rssm import RSSM

# Profiler ranges of an update's phases (bench_dreamer --parts profile sums the kernels in each);
# a range costs about a microsecond when no profiler runs. On CUDA the backward pass runs in the
# autograd engine's thread, outside these ranges: the profile reports it as what the ranges leave.
UPDATE_PHASES = ('update/world_model', 'update/imagine', 'update/actor_critic', 'update/backward',
                 'update/optimizer')
phase = torch.profiler.record_function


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
            actor, critic = list(self.net.actor.parameters()), list(self.critic.parameters())
            ids = {id(p) for p in actor + critic}
            world_model = [p for p in self.modules.parameters() if id(p) not in ids]
            # three groups, as the 2023 agent's three optimizers (for LaProp, whose every step is
            # per tensor, the same update as one group)
            ac = {'lr': o.ac_lr or o.lr, 'eps': o.ac_eps or o.eps, 'clip': o.ac_clip}
            groups = [{'params': world_model, 'lr': o.wm_lr or o.lr, 'eps': o.wm_eps or o.eps, 'clip': o.wm_clip},
                      {'params': actor, **ac}, {'params': critic, **ac}]
            self.opt = LaProp(groups, o.lr, o.warmup, o.agc, o.pmin, o.beta1, o.beta2, o.eps, kind=o.kind)
        self._metric_names: list[str] | None = None

    def parameter_counts(self) -> dict[str, int]:
        def n(m):
            return sum(p.numel() for p in m.parameters())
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
                self._graphs['train'] = GraphedFunction(lambda d: self._update(d, graph=True),
                                                       stream=self.capture_stream())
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


# --- parameter counts -----------------------------------------------------------------------------

def parameter_counts(config: Config, obs_space: dict | None = None, act_dim: int | None = None,
                     verbose: bool = False) -> dict[str, int]:
    """Trainable parameters per part, the total, and the part needed to act (encoder, RSSM
    without the prior, actor). Without spaces, the paper's spaces of the preset are used
    (proprioceptive for the size presets)."""
    if obs_space is None:
        obs_space, act_dim = PAPER_SPACES.get(config.preset, PAPER_SPACES['paper_proprio'])
    agent = Agent(obs_space, act_dim, config, device='meta')
    counts = agent.parameter_counts()
    if verbose:
        print(f'DreamerV3 {config.preset}: {counts["total"] / 1e6:.1f}M parameters')
        for name, n in counts.items():
            print(f'  {name:>10}: {n:>12,}')
    return counts


def print_parameter_table() -> None:
    """Parameter counts of every preset with the proprioceptive and the visual spaces."""
    spaces = {'proprio': PAPER_SPACES['paper_proprio'], 'visual': PAPER_SPACES['paper_visual']}
    print(f'{"preset":>14} {"obs":>8} {"total":>9} {"world model":>12} {"actor":>8} '
          f'{"critic":>8} {"to act":>8}')
    for preset in PRESETS:
        for name, (space, act_dim) in spaces.items():
            c = parameter_counts(make_config(preset), space, act_dim)
            print(f'{preset:>14} {name:>8} {c["total"] / 1e6:>8.2f}M {c["world_model"] / 1e6:>11.2f}M '
                  f'{c["actor"] / 1e6:>7.2f}M {c["critic"] / 1e6:>7.2f}M {c["inference"] / 1e6:>7.2f}M')
