"""DreamerV3 core (regolith_policy.dreamer) against hand-computed values, plus checkpoints and the
replay. The learning check is in test_dreamer_learning.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from regolith_policy.dreamer import (
    PAPER_SPACES,
    Agent,
    CheckpointError,
    Replay,
    Space,
    Trainer,
    lambda_return,
    load_policy,
    make_config,
    memory_report,
    parameter_counts,
)
from regolith_policy.dreamer.agent import ReturnNorm, percentiles
from regolith_policy.dreamer.distributions import (
    BoundedNormal,
    OneHotDist,
    TwoHot,
    symexp,
    symlog,
    twohot_bins,
    twohot_encode,
    twohot_mean,
)
from regolith_policy.dreamer.networks import BlockLinear, Linear, RMSNorm
from regolith_policy.dreamer.optim import LaProp, agc_factors
from regolith_policy.dreamer.rssm import RSSM

torch.set_num_threads(1)   # 2 shared cores: one thread avoids oversubscription stalls

SPACE = {'state': Space((4,), 'float32'), 'image': Space((16, 16, 1), 'uint8')}


def tiny_config(**kw):
    return make_config('debug', {'run.batch_size': 4, 'run.batch_length': 8, **kw})


def random_obs(B, space=SPACE, first=None, rng=np.random.default_rng(0)):
    obs = {k: (rng.integers(0, 256, (B, *s.shape), np.uint8) if s.dtype == 'uint8'
               else rng.standard_normal((B, *s.shape)).astype(np.float32)) for k, s in space.items()}
    obs['is_first'] = np.ones(B, bool) if first is None else first
    obs.update(reward=rng.standard_normal(B).astype(np.float32), is_last=np.zeros(B, bool),
               is_terminal=np.zeros(B, bool))
    return obs


def filled_replay(agent, config, steps=40, envs=2):
    replay = Replay(agent.obs_space, agent.act_dim, config, envs,
                    latent=(config.model.deter, config.model.stoch))
    carry = agent.initial(envs)
    for t in range(steps):
        obs = random_obs(envs, agent.obs_space, first=np.full(envs, t == 0))
        carry, action, out = agent.policy(carry, obs)
        replay.add({**obs, 'action': action, **out})
    return replay


# --- distributions -------------------------------------------------------------------------------

def test_symlog_symexp_inverse():
    x = torch.tensor([-1e6, -100.0, -1.0, -1e-3, 0.0, 1e-3, 0.5, 1.0, 100.0, 1e6], dtype=torch.float64)
    assert torch.allclose(symexp(symlog(x)), x, rtol=1e-12)
    assert symlog(torch.tensor(math.e - 1)).item() == pytest.approx(1.0)
    assert symlog(torch.tensor(-(math.e - 1))).item() == pytest.approx(-1.0)


def test_twohot_bins_roundtrip_and_raw_space_weights():
    bins = twohot_bins(255)
    assert bins.numel() == 255 and bins[127] == 0
    assert torch.equal(bins, -bins.flip(0))                       # exactly symmetric
    expected = symexp(torch.linspace(-20, 20, 255, dtype=torch.float64)).float()
    assert torch.allclose(bins, expected, rtol=1e-5)
    x = torch.tensor([0.0, 0.1, -2.5, 17.0, -1234.5, 3e4])
    w = twohot_encode(x, bins)
    assert torch.allclose(w.sum(-1), torch.ones(6))
    assert ((w > 0).sum(-1) <= 2).all()
    assert torch.allclose(twohot_mean(w, bins), x, rtol=1e-5, atol=1e-6)   # decode(encode(x)) = x
    # 0.1 lies between bins 127 (0) and 128 (symexp(20/127) = 0.17); weights linear in raw space.
    b1 = bins[128].item()
    assert 0.1 < b1 < bins[129]
    assert w[1, 127].item() == pytest.approx((b1 - 0.1) / b1, rel=1e-5)
    assert w[1, 128].item() == pytest.approx(0.1 / b1, rel=1e-5)
    # Beyond the last bin: all weight on the edge.
    assert twohot_encode(torch.tensor([1e10]), bins)[0, -1] == 1


def test_twohot_prediction_exactly_zero_at_init():
    agent = Agent(SPACE, 2, tiny_config(), device='cpu')
    assert (agent.rew.out.weight == 0).all() and (agent.critic.out.weight == 0).all()
    feat = torch.randn(64, agent.net.dyn.feat_dim)
    assert (agent.rew(feat).pred() == 0).all()
    assert (agent.critic(feat).pred() == 0).all()
    # Random logits: the symmetric sum is the exact one up to float32 rounding of its terms (whose
    # sizes, up to 5e8 x p, and not the result's, set the rounding: the terms cancel)
    probs = torch.softmax(torch.randn(10, 255, generator=torch.Generator().manual_seed(0)), -1)
    bins = twohot_bins(255)
    exact = (probs.double() * bins.double()).sum(-1)
    terms = (probs.double() * bins.double()).abs().sum(-1)
    assert ((twohot_mean(probs, bins).double() - exact).abs() <= 1e-5 * terms).all()
    loss = TwoHot(torch.zeros(3, 255), bins).loss(torch.tensor([0.0, 5.0, -5.0]))
    assert torch.allclose(loss, torch.full((3,), math.log(255)))


def test_unimix_probabilities():
    logits = torch.tensor([[10.0, 0.0, -10.0, 0.0]])
    dist = OneHotDist(logits, unimix=0.01)
    soft = torch.softmax(logits, -1)
    assert torch.allclose(dist.probs, 0.99 * soft + 0.01 / 4)
    assert dist.probs.min() >= 0.01 / 4
    torch.manual_seed(0)
    big = OneHotDist(logits.expand(20000, 4), unimix=0.01)
    freq = big.sample().detach().mean(0)
    assert torch.allclose(freq, dist.probs[0], atol=0.01)


def test_straight_through_gradients():
    torch.manual_seed(0)
    logits = torch.randn(5, 3, 4, requires_grad=True)
    weights = torch.randn(5, 3, 4)
    sample = OneHotDist(logits, 0.01).sample()
    assert torch.equal(sample.detach(), torch.nn.functional.one_hot(sample.detach().argmax(-1), 4).float())
    (sample * weights).sum().backward()
    g_sample = logits.grad.clone()
    logits.grad = None
    (OneHotDist(logits, 0.01).probs * weights).sum().backward()
    assert torch.allclose(g_sample, logits.grad, atol=1e-6)


def test_bounded_normal_policy():
    dist = BoundedNormal(torch.tensor([[0.0, 100.0]]), torch.tensor([[-100.0, 100.0]]))
    assert torch.allclose(dist.mean, torch.tensor([[0.0, 1.0]]))
    assert torch.allclose(dist.std, torch.tensor([[0.1, 1.0]]))        # 0.9 sigmoid(x + 2) + 0.1
    d0 = BoundedNormal(torch.zeros(1, 1), torch.zeros(1, 1))
    assert d0.std.item() == pytest.approx(0.9 / (1 + math.exp(-2)) + 0.1)
    x = torch.tensor([[0.3]])
    ref = torch.distributions.Normal(d0.mean, d0.std)
    assert d0.log_prob(x).item() == pytest.approx(ref.log_prob(x).sum().item(), rel=1e-6)
    assert d0.entropy().item() == pytest.approx(ref.entropy().sum().item(), rel=1e-6)


# --- returns and losses --------------------------------------------------------------------------

def test_lambda_return_hand_example():
    # Imagination form: 3 steps, the reward of step t+1 is earned on arriving there; continue
    # probabilities c are the discounts; last = 0; the final value bootstraps.
    rew = torch.tensor([[9.0, 1.0, 2.0, 3.0]])        # rew[0] (the start state's) is never used
    con = torch.tensor([[1.0, 0.9, 0.5, 1.0]])
    val = torch.tensor([[7.0, 10.0, 20.0, 30.0]])
    lam = 0.5
    # R2 = r3 + c3 ((1 - lam) v3 + lam v3) = 3 + 30 = 33
    # R1 = r2 + c2 ((1 - lam) v2 + lam R2) = 2 + 0.5 (10 + 16.5) = 15.25
    # R0 = r1 + c1 ((1 - lam) v1 + lam R1) = 1 + 0.9 (5 + 7.625) = 12.3625
    ret = lambda_return(torch.zeros_like(con), 1 - con, rew, val, 1.0, lam)
    assert torch.allclose(ret, torch.tensor([[12.3625, 15.25, 33.0]]))
    # Replay form: discount 0.9, a terminal at step 2 stops the return, is_last at step 3 cuts
    # the lambda recursion (the bootstrap is used alone there).
    term = torch.tensor([[0.0, 0.0, 1.0, 0.0]])
    last = torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    boot = torch.tensor([[0.0, 4.0, 8.0, 16.0]])
    ret = lambda_return(last, term, rew, boot, 0.9, lam)
    r2 = 3 + 0.9 * 16                       # last: R2 = r3 + g v3
    r1 = 2 + 0.0                            # terminal step 2: no value beyond it
    r0 = 1 + 0.9 * (0.5 * 4 + 0.5 * r1)
    assert torch.allclose(ret, torch.tensor([[r0, r1, r2]]))


def test_kl_free_nats_after_summing_latents():
    cfg = tiny_config()
    rssm = RSSM(cfg.model, 8, 2)
    S, C = cfg.model.stoch, cfg.model.classes
    post = torch.zeros(1, 1, S, C)
    prior = torch.zeros(1, 1, S, C)
    post[..., 0] = 2.5                         # each latent: a KL below one nat
    per_latent = OneHotDist(post, 0.01).kl(OneHotDist(prior, 0.01))[0, 0, 0].item()
    assert per_latent < 1.0 and per_latent * S > 1.0  # per-latent clipping would give S * 1 nat
    prior.requires_grad_(True)
    dyn, rep, _ = rssm.kl_losses(post, prior, free_nats=1.0)
    assert dyn.item() == pytest.approx(per_latent * S, rel=1e-5)
    assert rep.item() == pytest.approx(per_latent * S, rel=1e-5)
    # Below one nat in total: clipped to exactly 1 and no gradient.
    small = torch.zeros(1, 1, S, C)
    small[..., 0] = 0.05
    small_prior = torch.zeros(1, 1, S, C, requires_grad=True)
    dyn, _, _ = rssm.kl_losses(small, small_prior, free_nats=1.0)
    assert dyn.item() == 1.0
    dyn.sum().backward()
    assert (small_prior.grad == 0).all()


def test_return_normalization_percentiles_and_floor():
    x = torch.arange(101, dtype=torch.float32)
    lo, hi = percentiles(x, (0.05, 0.95))
    assert (lo.item(), hi.item()) == (5.0, 95.0)
    two = percentiles(torch.tensor([0.0, 10.0]), (0.05, 0.95))       # linear interpolation
    assert [v.item() for v in two] == pytest.approx([0.5, 9.5])
    norm = ReturnNorm(decay=0.99, limit=1.0)
    scale = norm.update(x)
    assert norm.lo.item() == pytest.approx(0.05) and norm.hi.item() == pytest.approx(0.95)
    assert scale.item() == 1.0                  # max(1, 0.9): small returns are not scaled up
    for _ in range(2000):
        scale = norm.update(x)
    assert scale.item() == pytest.approx(90.0, rel=1e-3)
    small = ReturnNorm()
    for _ in range(2000):
        s = small.update(torch.linspace(0, 0.5, 100))
    assert s.item() == 1.0


# --- networks ------------------------------------------------------------------------------------

def test_init_std_zero_heads_and_rmsnorm():
    torch.manual_seed(0)
    lin = Linear(1000, 400)
    sigma = 1.1368 * math.sqrt(1 / 1000)
    # A normal truncated at +-2 sigma has std 0.8796 sigma: 1.1368 restores ~sqrt(1 / fan_in).
    assert lin.weight.std().item() == pytest.approx(math.sqrt(1 / 1000), rel=0.02)
    assert lin.weight.abs().max().item() <= 2 * sigma + 1e-7
    assert (lin.bias == 0).all()
    blk = BlockLinear(800, 400, blocks=8)
    assert blk.weight.shape == (8, 100, 50)
    assert blk.weight.std().item() == pytest.approx(math.sqrt(1 / 800), rel=0.03)  # full fan-in
    x = torch.randn(3, 800)
    ref = torch.stack([x[:, i * 100:(i + 1) * 100] @ blk.weight[i] for i in range(8)], 1).reshape(3, 400)
    assert torch.allclose(blk(x), ref, atol=1e-5)
    norm = RMSNorm(6, eps=1e-4)
    assert [n for n, _ in norm.named_parameters()] == ['scale']
    v = torch.tensor([[1.0, -2.0, 3.0, 0.0, 1.0, 5.0]])
    assert torch.allclose(norm(v), v / torch.sqrt((v ** 2).mean() + 1e-4))
    with torch.no_grad():
        norm.scale.copy_(torch.linspace(0.5, 2.0, 6))
    xs = torch.randn(4, 3, 6)
    ref = xs / torch.sqrt((xs ** 2).mean(-1, keepdim=True) + 1e-4) * norm.scale
    assert torch.allclose(norm(xs), ref, atol=1e-6)
    half = norm(xs.bfloat16())   # computed in float32, returned in the input's dtype
    assert half.dtype == torch.bfloat16 and torch.allclose(half.float(), ref, atol=0.03)
    chan = RMSNorm(3, eps=1e-4, dim=-3)   # over the channels of (N, C, H, W) maps
    maps = torch.randn(2, 3, 4, 5)
    assert torch.allclose(chan(maps), maps / torch.sqrt((maps ** 2).mean(1, keepdim=True) + 1e-4), atol=1e-6)
    agent = Agent(SPACE, 2, tiny_config(), device='cpu')
    head = agent.net.actor.out.weight
    assert head.std().item() == pytest.approx(0.01 * math.sqrt(1 / head.shape[1]), rel=0.15)


def test_sequence_loops_cast_their_step_weights_once_under_autocast():
    """observe() under autocast without its cache (as inside a CUDA graph capture) casts the step
    weights once for the whole sequence instead of once per step, with the same values; the
    weight gradients agree with per-step casts up to bf16 summation (they sum in bf16, then cast)."""
    from torch.utils._python_dispatch import TorchDispatchMode
    m = tiny_config().model
    torch.manual_seed(0)
    rssm = RSSM(m, 8, 3)
    B, T = 4, 6
    embed, act = torch.randn(B, T, 8), torch.randn(B, T, 3)
    first = torch.zeros(B, T, dtype=torch.bool)
    shape = tuple(rssm.dynhid.weight.shape)

    class CountCasts(TorchDispatchMode):
        casts = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func is torch.ops.aten._to_copy.default and tuple(args[0].shape) == shape:
                CountCasts.casts += 1
            return func(*args, **(kwargs or {}))

    def run(cast_once):
        rssm.zero_grad()
        CountCasts.casts = 0
        torch.manual_seed(1)
        with torch.autocast('cpu', dtype=torch.bfloat16, cache_enabled=False):
            if not cast_once:
                rssm.loop_weights = lambda names: {}
            with CountCasts():
                post = rssm.observe(rssm.initial(B), embed, act, first)
            rssm.__dict__.pop('loop_weights', None)
            loss = post['deter'].float().square().mean() + post['logits'].float().square().mean()
        loss.backward()
        return post, rssm.dynhid.weight.grad.clone(), CountCasts.casts

    once, grad_once, casts_once = run(True)
    every, grad_every, casts_every = run(False)
    assert casts_every == T and casts_once == 1
    assert torch.equal(once['deter'], every['deter']) and torch.equal(once['logits'], every['logits'])
    assert grad_once.abs().max() > 0
    err = (grad_once - grad_every).norm() / grad_every.norm()
    assert err < 0.02, err
    # Without autocast there is nothing to cast.
    assert rssm.loop_weights(('dynhid',)) == {}


def test_block_gru_shapes_and_reset_on_is_first():
    cfg = tiny_config()
    m = cfg.model
    rssm = RSSM(m, 8, 3)
    B = 5
    deter, stoch = torch.randn(B, m.deter).tanh(), OneHotDist(torch.randn(B, m.stoch, m.classes)).sample()
    action, embed = torch.randn(B, 3), torch.randn(B, 8)
    first = torch.tensor([True, False, True, False, False])
    torch.manual_seed(1)
    d1, s1, logits = rssm.obs_step(deter, stoch, action, embed, first)
    assert d1.shape == (B, m.deter) and s1.shape == (B, m.stoch, m.classes)
    assert logits.shape == (B, m.stoch, m.classes)
    assert (d1.abs() <= 1).all()                             # convex mix of tanh and old state
    zero = rssm.core(torch.zeros(B, m.deter), torch.zeros(B, m.stoch, m.classes), torch.zeros(B, 3))
    assert torch.allclose(d1[first], zero[first], atol=1e-6)  # deter, stoch and action were reset
    kept = rssm.core(deter, stoch, action)
    assert torch.allclose(d1[~first], kept[~first], atol=1e-6)
    # Action normalization a / max(1, |a|): large actions act like their clipped value.
    big = action.sign() * (1 + action.abs())                   # every |a| > 1
    assert torch.allclose(rssm.core(deter, stoch, big), rssm.core(deter, stoch, action.sign()),
                          atol=1e-6)
    post = rssm.observe(rssm.initial(B), torch.randn(B, 6, 8), torch.randn(B, 6, 3),
                        torch.zeros(B, 6, dtype=torch.bool))
    assert post['deter'].shape == (B, 6, m.deter) and post['stoch'].shape == (B, 6, m.stoch, m.classes)
    traj, acts = rssm.imagine({'deter': deter, 'stoch': stoch}, lambda f: torch.zeros(f.shape[0], 3), 4)
    assert traj['deter'].shape == (B, 5, m.deter) and acts.shape == (B, 5, 3)


def test_policy_resets_carry_on_is_first():
    agent = Agent(SPACE, 2, tiny_config(), device='cpu')
    obs = random_obs(3, first=np.array([True, True, True]))
    carry = agent.initial(3)
    for _ in range(3):
        carry, action, out = agent.policy(carry, {**obs, 'is_first': np.zeros(3, bool)}, 'eval')
    assert action.shape == (3, 2) and action.dtype == np.float32 and np.abs(action).max() <= 1
    assert out['deter'].dtype == np.float16 and out['stoch'].shape == (3, agent.config.model.stoch)
    mixed = {**obs, 'is_first': np.array([True, False, True])}
    torch.manual_seed(0)
    c1, _, _ = agent.policy(carry, mixed, 'eval')
    torch.manual_seed(0)
    c0, _, _ = agent.policy(agent.initial(3), mixed, 'eval')
    reset = torch.tensor([True, False, True])
    assert torch.allclose(c1['deter'][reset], c0['deter'][reset])
    assert not torch.allclose(c1['deter'][~reset], c0['deter'][~reset])
    with pytest.raises(ValueError):
        agent.policy(carry, obs, 'greedy')


# --- optimizer -----------------------------------------------------------------------------------

def test_agc_clipping_factor():
    p = torch.tensor([3.0, 4.0])                      # |p| = 5
    q = torch.zeros(2)                                # |p| < pmin: the floor 1e-3 applies
    g = torch.tensor([30.0, 40.0])                    # |g| = 50 > 0.3 * 5 = 1.5
    h = torch.tensor([0.0, 2e-4])                     # |h| = 2e-4 < 0.3 * 1e-3 = 3e-4
    k = torch.tensor([0.0, 6e-4])                     # |k| = 6e-4 = 2 * 3e-4
    factor, gnorm, pnorm = agc_factors([g, h, k], [p, q, q], clip=0.3, pmin=1e-3)
    assert torch.allclose(factor, torch.tensor([1.5 / 50, 1.0, 0.5]))
    assert torch.allclose(gnorm, torch.tensor([50.0, 2e-4, 6e-4]))
    # Inside the optimizer: the clipped gradient is what LaProp sees (one step, beta2 = 0:
    # u = g / |g| elementwise either way, so check the clip fraction it reports).
    params = [torch.nn.Parameter(p.clone()), torch.nn.Parameter(q.clone())]
    params[0].grad, params[1].grad = g.clone(), h.clone()
    stats = LaProp(params, lr=1.0, warmup=0, agc=0.3, pmin=1e-3).step()
    assert stats['clip_frac'].item() == 0.5


def test_laprop_step_hand_example():
    p = torch.nn.Parameter(torch.tensor([1.0, -2.0]))
    opt = LaProp([p], lr=0.1, warmup=0, agc=1e9, beta1=0.9, beta2=0.999, eps=1e-20)  # no clip
    g1, g2 = torch.tensor([0.5, -4.0]), torch.tensor([1.0, 2.0])
    p.grad = g1.clone()
    opt.step()
    # t=1: nu_hat = g1^2, u = sign(g1), mu_hat = u  ->  p -= 0.1 sign(g1)
    assert torch.allclose(p.data, torch.tensor([0.9, -1.9]))
    p.grad = g2.clone()
    opt.step()
    nu = 0.999 * 0.001 * g1 ** 2 + 0.001 * g2 ** 2
    u2 = g2 / torch.sqrt(nu / (1 - 0.999 ** 2))
    mu = 0.9 * 0.1 * torch.sign(g1) + 0.1 * u2
    expected = torch.tensor([0.9, -1.9]) - 0.1 * mu / (1 - 0.9 ** 2)
    assert torch.allclose(p.data, expected, atol=1e-6)
    # Warmup: update k uses lr * (k - 1) / warmup, so the first update is zero.
    w = torch.nn.Parameter(torch.ones(1))
    opt = LaProp([w], lr=0.1, warmup=10)
    w.grad = torch.ones(1)
    opt.step()
    assert w.item() == 1.0
    w.grad = torch.ones(1)
    opt.step()
    assert w.item() == pytest.approx(1.0 - 0.01, rel=1e-4)
    # Parameter groups keep their own rates: the first step moves each by its lr (u = sign(g)).
    a, b = torch.nn.Parameter(torch.zeros(2)), torch.nn.Parameter(torch.zeros(1))
    opt = LaProp([{'params': [a], 'lr': 0.1}, {'params': [b], 'lr': 0.3}], lr=0.2, warmup=0, agc=1e9)
    a.grad, b.grad = torch.tensor([2.0, -1.0]), torch.tensor([5.0])
    stats = opt.step()
    assert torch.allclose(a.data, torch.tensor([-0.1, 0.1])) and torch.allclose(b.data, torch.tensor([-0.3]))
    assert stats['grad_norm'].item() == pytest.approx(math.hypot(math.sqrt(5.0), 5.0))


def test_world_model_and_actor_critic_learning_rates():
    agent = Agent(SPACE, 2, tiny_config(**{'opt.wm_lr': 1e-4, 'opt.ac_lr': 3e-5}), device='cpu')
    wm, actor, critic = agent.opt.param_groups
    assert (wm['lr'], actor['lr'], critic['lr']) == (1e-4, 3e-5, 3e-5)
    assert {id(p) for p in actor['params']} == {id(p) for p in agent.net.actor.parameters()}
    assert {id(p) for p in critic['params']} == {id(p) for p in agent.critic.parameters()}
    expected = {id(p) for p in [*agent.net.actor.parameters(), *agent.critic.parameters()]}
    everything = {id(p) for p in agent.modules.parameters()}
    assert {id(p) for p in wm['params']} == everything - expected
    assert any(p is agent.net.enc.mlp[0][0].weight for p in wm['params'])
    default = Agent(SPACE, 2, tiny_config(), device='cpu')
    assert [g['lr'] for g in default.opt.param_groups] == [default.config.opt.lr] * 3


def test_laprop_groups_do_not_change_its_update():
    # Every LaProp step is per tensor: three groups of one rate move the parameters exactly as one.
    torch.manual_seed(0)
    init = [torch.randn(3, 2), torch.randn(4), torch.randn(2, 2)]
    one = [torch.nn.Parameter(x.clone()) for x in init]
    three = [torch.nn.Parameter(x.clone()) for x in init]
    opt_one = LaProp(one, lr=0.01, warmup=2)
    opt_three = LaProp([{'params': [p]} for p in three], lr=0.01, warmup=2)
    for _ in range(4):
        grads = [torch.randn_like(x) for x in init]
        for ps, opt in ((one, opt_one), (three, opt_three)):
            for p, g in zip(ps, grads):
                p.grad = g.clone()
            opt.step()
    assert all(torch.equal(a, b) for a, b in zip(one, three))


def test_adam_step_and_global_norm_clip():
    # kind='adam' (the 2023 agent's): moments of the raw gradient, no AGC, the group's gradient
    # scaled to at most `clip` in global norm; checked against torch.optim.Adam on the clipped gradient.
    torch.manual_seed(1)
    init = [torch.randn(5), torch.randn(2, 3)]
    ours = [torch.nn.Parameter(x.clone()) for x in init]
    ref = [torch.nn.Parameter(x.clone()) for x in init]
    opt = LaProp(ours, lr=0.05, warmup=0, eps=1e-5, kind='adam', clip=2.0)
    adam = torch.optim.Adam(ref, lr=0.05, betas=(0.9, 0.999), eps=1e-5)
    for k in range(5):
        grads = [torch.randn_like(x) * (10.0 if k % 2 else 0.1) for x in init]  # clipped, unclipped
        norm = torch.sqrt(sum((g ** 2).sum() for g in grads))
        scale = min(1.0, 2.0 / norm.item())
        for p, q, g in zip(ours, ref, grads):
            p.grad, q.grad = g.clone(), g * scale
        stats = opt.step()
        adam.step()
        assert stats['clip_frac'].item() == (1.0 if scale < 1 else 0.0)
        assert all(torch.allclose(p, q, rtol=1e-5, atol=1e-6) for p, q in zip(ours, ref))
    # clip 0: no clipping at all, whatever the norm
    p = torch.nn.Parameter(torch.zeros(2))
    p.grad = torch.tensor([300.0, 400.0])
    assert LaProp([p], lr=0.1, warmup=0, kind='adam').step()['clip_frac'].item() == 0.0
    with pytest.raises(ValueError, match='laprop'):
        LaProp([p], kind='sgd')


# --- replay --------------------------------------------------------------------------------------

def test_replay_online_uniform_and_latent_writeback():
    cfg = make_config('debug', {'run.batch_length': 4, 'replay.capacity': 60})
    space = {'x': Space((1,), 'float32')}
    replay = Replay(space, 1, cfg, num_envs=2, latent=(3, 2), seed=0)
    assert replay.length == 5 and replay.cap == 30
    for t in range(12):
        replay.add({'x': np.array([[t], [100 + t]], np.float32), 'action': np.zeros((2, 1)),
                    'reward': np.zeros(2), 'is_first': np.array([t == 0] * 2),
                    'is_last': np.zeros(2, bool), 'is_terminal': np.zeros(2, bool),
                    'deter': np.full((2, 3), t, np.float16), 'stoch': np.zeros((2, 2), np.uint8)})
    # Online: the fresh windows [0, 5) and [5, 10) of both envs come first, each exactly once.
    online = replay.sample(4)
    starts = sorted(map(tuple, online['index'].tolist()))
    assert starts == [(0, 0), (0, 5), (1, 0), (1, 5)]
    assert len(replay.queue) == 0
    for row, (env, start) in zip(online['x'][..., 0], online['index']):
        assert list(row) == [100 * env + start + i for i in range(5)]   # contiguous, one env
    assert online['is_first'][:, 0].all()                                # sequence start
    # The stored latent of the first step seeds the sequence.
    assert np.array_equal(online['deter0'][:, 0], online['index'][:, 1].astype(np.float16))
    # Uniform: every valid window (8 per env) is drawn, nothing crosses the write head.
    seen = set()
    for _ in range(50):
        b = replay.sample(8)
        seen |= set(map(tuple, b['index'].tolist()))
        assert (b['index'][:, 1] + 5 <= 12).all()
    assert seen == {(e, s) for e in (0, 1) for s in range(8)}
    # Write-back: refreshed latents land on steps start+1 .. start+T of that env.
    index = np.array([[1, 2]])
    replay.write_latents(index, np.full((1, 4, 3), -7, np.float16), np.ones((1, 4, 2), np.uint8))
    assert (replay.data['deter'][1, 3:7] == -7).all() and (replay.data['deter'][1, 2] == 2).all()
    assert (replay.data['deter'][0, 3:7] != -7).all()
    assert (replay.data['stoch'][1, 3:7] == 1).all()
    # Ring: after wrapping, old windows are gone and write-backs to them are dropped.
    for t in range(12, 40):
        replay.add({'x': np.array([[t], [100 + t]], np.float32), 'action': np.zeros((2, 1)),
                    'reward': np.zeros(2), 'is_first': np.zeros(2, bool),
                    'is_last': np.zeros(2, bool), 'is_terminal': np.zeros(2, bool)})
    b = replay.sample(64)
    assert (b['index'][:, 1] >= 40 - 30).all()
    replay.write_latents(np.array([[0, 0]]), np.full((1, 4, 3), 5, np.float16), np.zeros((1, 4, 2), np.uint8))
    assert not (replay.data['deter'] == 5).any()


def test_replay_storage_is_compact():
    cfg = make_config('paper_visual')
    proprio = memory_report(*PAPER_SPACES['paper_proprio'], make_config('paper_proprio'))
    visual = memory_report(*PAPER_SPACES['paper_visual'], cfg)
    assert visual['fields']['depth0'] == 128 * 128                      # uint8 depth
    assert proprio['fields']['proprio'] == 23 * 2                       # float16 vectors
    assert proprio['fields']['deter'] == 6144 * 2 and proprio['fields']['stoch'] == 32
    assert proprio['bytes_per_transition'] < 12_500
    assert visual['total_gib'] < 110                                    # fits 128 GiB of RAM
    # float images in [0, 1] are quantized on insert.
    space = {'depth': Space((4, 4, 1), 'float32')}
    small = make_config('debug', {'run.batch_length': 2})
    r = Replay(space, 1, small, 1)
    r.add({'depth': np.full((1, 4, 4, 1), 0.5, np.float32), 'action': np.zeros((1, 1)),
           'reward': np.zeros(1), 'is_first': np.ones(1, bool), 'is_last': np.zeros(1, bool),
           'is_terminal': np.zeros(1, bool)})
    assert r.data['depth'].dtype == np.uint8 and r.data['depth'][0, 0, 0, 0, 0] == 128
    # int8 latents: half the bytes, deter back within 1/254.
    cfg8 = make_config('paper_visual', {'replay.latent_dtype': 'int8'})
    assert memory_report(*PAPER_SPACES['paper_visual'], cfg8)['fields']['deter'] == 6144
    q = Replay({'x': Space((1,), 'float32')}, 1, make_config('debug', {'run.batch_length': 2,
               'replay.latent_dtype': 'int8'}), 1, latent=(4, 2))
    deter = np.array([[-1.0, -0.3, 0.0, 0.77]], np.float32)
    for t in range(3):
        q.add({'x': np.zeros((1, 1)), 'action': np.zeros((1, 1)), 'reward': np.zeros(1),
               'is_first': np.array([t == 0]), 'is_last': np.zeros(1, bool),
               'is_terminal': np.zeros(1, bool), 'deter': deter, 'stoch': np.zeros((1, 2))})
    np.testing.assert_allclose(q.sample(1)['deter0'], deter, atol=1 / 254)


def test_parameter_counts_match_the_paper():
    counts = {p: parameter_counts(make_config(p), *PAPER_SPACES[p]) for p in PAPER_SPACES}
    assert 84e6 < counts['paper_proprio']['total'] < 88e6               # paper: 86M
    assert 125e6 < counts['paper_visual']['total'] < 135e6              # paper: 130M
    small = parameter_counts(make_config('debug'))
    assert small['total'] < 1e6
    assert small['inference'] == small['encoder'] + small['rssm'] + small['actor']


# --- training, checkpoints, export ---------------------------------------------------------------

def test_train_step_and_checkpoint_roundtrip(tmp_path):
    cfg = tiny_config()
    agent = Agent(SPACE, 2, cfg, device='cpu')
    replay = filled_replay(agent, cfg)
    before = replay.data['deter'].copy()
    batch = replay.sample(cfg.run.batch_size)
    metrics = agent.train(batch, replay)
    assert all(np.isfinite(v) for v in metrics.values()), metrics
    for key in ('loss/dyn', 'loss/rep', 'loss/rec', 'loss/rew', 'loss/con', 'loss/policy',
                'loss/value', 'loss/repval', 'ac/ret_scale', 'opt/grad_norm'):
        assert key in metrics
    assert metrics['loss/dyn'] >= 1.0 and metrics['loss/rep'] >= 1.0      # free nats floor
    assert (replay.data['deter'] != before).any()                         # latents refreshed
    agent.train(replay.sample(cfg.run.batch_size), replay)

    path = agent.save(tmp_path / 'ckpt' / 'checkpoint.safetensors', extra={'step': 7})
    assert (tmp_path / 'ckpt' / 'config.json').exists()
    other = Agent(SPACE, 2, cfg, device='cpu')
    assert other.load(path) == {'step': 7}
    for a, b in zip(agent.modules.parameters(), other.modules.parameters()):
        assert torch.equal(a, b)
    assert torch.equal(agent.opt.count, other.opt.count)
    for (_pa, sa), (_pb, sb) in zip(agent.opt.state.items(), other.opt.state.items()):
        assert torch.equal(sa['nu'], sb['nu']) and torch.equal(sa['mu'], sb['mu'])
    assert torch.equal(agent.retnorm.hi, other.retnorm.hi)

    # Inference-only export: no decoder, reward/continue heads, critic or prior; same actions.
    export = agent.export_policy(tmp_path / 'export' / 'policy.safetensors')
    from safetensors.torch import load_file
    keys = load_file(str(export)).keys()
    assert not any(k.startswith(('dec', 'rew', 'con', 'critic', 'slow', 'opt')) for k in keys)
    assert not any('prior' in k for k in keys)
    assert not load_policy(path, device='cpu').net.dyn.has_prior     # a full checkpoint also acts
    policy = load_policy(export, device='cpu')
    assert not hasattr(policy, 'dec') and not policy.net.dyn.has_prior
    obs = random_obs(2, first=np.ones(2, bool))
    ca, cb = agent.initial(2), policy.initial(2)
    for t in range(3):
        torch.manual_seed(t)
        ca, act_a, _ = agent.policy(ca, obs, 'eval')
        torch.manual_seed(t)
        cb, act_b, _ = policy.policy(cb, obs, 'eval')
        obs = {**obs, 'is_first': np.zeros(2, bool)}
        np.testing.assert_allclose(act_a, act_b, atol=1e-6)
    assert policy.parameter_counts()['inference'] == agent.parameter_counts()['inference']


def test_backprop_actor_gradient_reaches_the_actor_alone():
    """actor_grad='backprop' (the 2023 agent): the actor's loss is -adv through the imagined
    rollout; its gradient goes to the actor's parameters only, the world model and critic get
    exactly the gradient of the other losses, and the actor's gradient does not depend on the
    log-probabilities (REINFORCE's does)."""
    torch.manual_seed(0)
    cfg = tiny_config(**{'loss.actor_grad': 'backprop', 'loss.actent': 0.0})
    agent = Agent(SPACE, 2, cfg, device='cpu')
    replay = filled_replay(agent, cfg)
    for _ in range(3):   # the reward and value heads start at exactly 0: no gradient to pass on
        agent.train(replay.sample(cfg.run.batch_size))
    batch = replay.sample(cfg.run.batch_size)
    data = {k: torch.as_tensor(v) for k, v in batch.items() if k != 'index'}
    actor = set(agent.net.actor.parameters())
    others = [p for p in agent.modules.parameters() if p not in actor]

    def grads(which):
        agent.opt.zero_grad(set_to_none=True)
        torch.manual_seed(1)
        state = {k: v.clone() for k, v in agent.retnorm.state_dict().items()}
        loss, actor_loss, _, _ = agent.loss(data)
        agent.retnorm.load_state_dict(state)
        if which in ('loss', 'both'):
            loss.backward()
        if which in ('actor', 'both'):
            actor_loss.backward(inputs=list(agent.net.actor.parameters()))
        return [None if p.grad is None else p.grad.clone() for p in agent.modules.parameters()]

    only_loss, only_actor, both = grads('loss'), grads('actor'), grads('both')
    params = list(agent.modules.parameters())
    for p, g_loss, g_actor, g_both in zip(params, only_loss, only_actor, both):
        if p in actor:
            assert g_loss is None or not g_loss.any()          # the total holds no actor term
            assert g_actor is not None
            torch.testing.assert_close(g_both, g_actor)
        else:
            assert g_actor is None                             # nothing leaks into the model
            if g_loss is not None:
                torch.testing.assert_close(g_both, g_loss)
    assert sum(g.abs().sum() for p, g in zip(params, only_actor) if p in actor) > 0
    assert any(g is not None and g.any() for p, g in zip(params, only_loss) if p in set(others))

    # REINFORCE's actor gradient is a different estimator of the same objective
    agent.config.loss.actor_grad = 'reinforce'
    reinforce = grads('loss')
    diff = sum((a - b).abs().sum() for p, a, b in zip(params, reinforce, only_actor) if p in actor)
    assert diff > 0
    with pytest.raises(ValueError, match='actor_grad'):
        Agent(SPACE, 2, tiny_config(**{'loss.actor_grad': 'dynamics'}), device='cpu')


def test_checkpoint_errors_name_the_file_and_the_mismatch(tmp_path):
    cfg = tiny_config()
    agent = Agent(SPACE, 2, cfg, device='cpu')
    missing = tmp_path / 'nope.safetensors'
    with pytest.raises(FileNotFoundError, match='nope.safetensors'):
        agent.load(missing)
    with pytest.raises(FileNotFoundError, match='nope.safetensors'):
        load_policy(missing)
    garbage = tmp_path / 'garbage.safetensors'
    garbage.write_bytes(b'not a checkpoint at all')
    with pytest.raises(CheckpointError, match='garbage.safetensors'):
        agent.load(garbage)
    path = agent.save(tmp_path / 'a.safetensors')
    wider = Agent(SPACE, 2, make_config('debug', {'model.deter': 256}), device='cpu')
    mismatch = r'a\.safetensors.*model\.deter is 128 in the checkpoint, 256 here'
    with pytest.raises(CheckpointError, match=mismatch):
        wider.load(path)
    other_space = Agent({'state': Space((5,), 'float32')}, 2, cfg, device='cpu')
    with pytest.raises(CheckpointError, match="observation 'image'"):
        other_space.load(path)
    with pytest.raises(CheckpointError, match='action size is 2 in the checkpoint, 3 here'):
        Agent(SPACE, 3, cfg, device='cpu').load(path)
    export = agent.export_policy(tmp_path / 'p.safetensors')
    with pytest.raises(CheckpointError, match=r'p\.safetensors.*inference-only'):
        agent.load(export)


def test_trainer_logs_plot_and_resume(tmp_path):
    from test_dreamer_learning import PointEnv
    cfg = make_config('debug', {'run.batch_size': 4, 'run.batch_length': 8, 'run.envs': 2,
                                'run.train_ratio': 16, 'run.log_every': 20})
    env = PointEnv(2, length=10)
    trainer = Trainer(env, cfg, tmp_path / 'run')
    assert trainer.ratio == 16 / (4 * 8)                 # updates per env step
    out = trainer.run(60)
    assert out['updates'] == pytest.approx((60 - 32) * trainer.ratio, abs=1)
    assert out['episodes'] >= 4
    trainer.save(replay=True)
    assert trainer.plot().exists()
    text = (tmp_path / 'run' / 'scalars.csv').read_text()
    assert 'episode/score' in text and 'train/loss/dyn' in text and 'episode/dist' in text
    resumed = Trainer(PointEnv(2, length=10), cfg, tmp_path / 'run')
    assert (resumed.step, resumed.updates) == (trainer.step, trainer.updates)
    assert len(resumed.replay) == len(trainer.replay)
    for a, b in zip(trainer.agent.modules.parameters(), resumed.agent.modules.parameters()):
        assert torch.equal(a, b)
    resumed.run(80)
    assert resumed.updates > trainer.updates


def test_benchmark_script_runs(tmp_path):
    import importlib.util
    import json
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / 'benchmarks' / 'bench_dreamer.py'
    spec = importlib.util.spec_from_file_location('bench_dreamer', path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / 'dreamer_cpu.json'
    bench.main(['--device', 'cpu', '--preset', 'debug', '--quick', '--threads', '1', '--envs', '2',
                '--train-ratio', '16', '--seconds', '1', '--out', str(out)])
    result = json.loads(out.read_text())
    assert result['torch'] == torch.__version__ and result['device_type'] == 'cpu'
    assert result['latency']['paper_proprio']['eager']['median_ms'] > 0
    assert result['throughput']['eager']['env_steps_per_s'] > 0
    assert result['replay_memory_2.5M']['paper_visual']['total_gib'] > 0


def test_dreamer_modules_import_each_other_without_a_cycle():
    """The import graph of dreamer/ (module-level and deferred imports alike) is acyclic: config
    below everything, the deployed policy below the agent that extends it, the trainer on top."""
    import ast
    from pathlib import Path

    import regolith_policy.dreamer as package
    root = Path(package.__file__).parent
    graph = {}
    for path in root.glob('*.py'):
        if path.name == '__init__.py':
            continue
        graph[path.stem] = {node.module.split('.')[0] for node in ast.walk(ast.parse(path.read_text()))
                            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module}
    assert {'agent', 'config', 'policy', 'models'} <= set(graph)
    done, path = set(), []

    def visit(name):
        assert name not in path, f'import cycle: {" -> ".join(path[path.index(name):] + [name])}'
        if name in done:
            return
        path.append(name)
        for dep in sorted(graph.get(name, ())):
            visit(dep)
        path.pop()
        done.add(name)

    for name in sorted(graph):
        visit(name)


def test_config_imports_without_torch():
    """Readers of a checkpoint's config.json need no torch: dreamer/config.py, loaded alone (not
    through the package, which imports the agent), builds a config with no torch module loaded."""
    import subprocess
    import sys
    from pathlib import Path

    import regolith_policy.dreamer.config as config
    code = ('import importlib.util, sys; '
            f"spec = importlib.util.spec_from_file_location('dreamer_config', {str(Path(config.__file__))!r}); "
            'module = importlib.util.module_from_spec(spec); sys.modules[spec.name] = module; '
            'spec.loader.exec_module(module); '
            "module.make_config('debug'); print([m for m in sys.modules if m.split('.')[0] == 'torch'][:3])")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == '[]', out.stdout
