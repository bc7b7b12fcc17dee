"""Int8 linear layers for CPU acting (regolith_policy.dreamer.int8) against independent
computations, and a low-precision policy against its float32 original."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from regolith_policy.dreamer import Agent, Space, int8, load_policy, make_config
from regolith_policy.dreamer.int8 import Int8BlockLinear, Int8Linear, _has_vnni, available, backend, quantize_int8_
from regolith_policy.dreamer.networks import BlockLinear, Linear
from regolith_policy.dreamer.policy import Policy

torch.set_num_threads(1)
pytestmark = pytest.mark.skipif(not available(), reason="no CPU int8 linear kernel in this torch")


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b.double()).norm() / b.double().norm())


def kernels() -> list[str]:
    """The preferred kernel, and the fallback where this torch has it too."""
    found = [backend()]
    if found[0] != 'int8pack' and hasattr(torch, '_weight_int8pack_mm'):
        found.append('int8pack')
    return found


@pytest.fixture(params=kernels())
def kernel(request, monkeypatch):
    monkeypatch.setattr(int8, 'backend', lambda: request.param)
    return request.param


def test_int8_linear_is_the_product_with_the_rounded_weights(kernel):
    torch.manual_seed(0)
    layer = Linear(300, 96)
    layer.bias.data.normal_()
    x = torch.randn(5, 300)
    q = Int8Linear(layer.weight, layer.bias)
    # independent: per-row symmetric rounding of the weights to 127 levels, float64 product
    w = layer.weight.detach().double()
    bias = layer.bias.detach().double()
    xd = x.double()
    assert q.kernel == kernel
    if kernel == 'fbgemm':
        # the input rounded to uint8 (7 bits without VNNI) over its range, zero included
        step = w.abs().amax(1, keepdim=True) / 127
        levels = 255 if _has_vnni() else 127
        lo, hi = min(float(xd.min()), 0.0), max(float(xd.max()), 0.0)
        x_step = (hi - lo) / levels
        zero = round(-lo / x_step)
        x_used = (torch.clamp(torch.round(xd / x_step) + zero, 0, levels) - zero) * x_step
        tolerance = 1e-6                             # integer products: exact up to float32 output
    else:
        step = (w.abs().amax(1, keepdim=True) / 127).bfloat16().double()   # bf16 scales
        x_used = x.bfloat16().double()               # bf16 activations
        tolerance = 3e-3                             # up to the bf16 output
    w_rounded = torch.round(w / step).clamp(-127, 127) * step
    expected = x_used @ w_rounded.T + bias
    with torch.no_grad():
        out = q(x)
        exact = layer(x)
    assert out.dtype == torch.float32 and out.shape == (5, 96)
    assert rel(out, expected) < tolerance           # what the kernel computes
    assert 1e-4 < rel(out, exact) < 2e-2            # quantized for real, and close to float32


def test_int8_block_linear_keeps_the_blocks_apart(kernel):
    torch.manual_seed(1)
    layer = BlockLinear(4 * 64, 4 * 48, 4)
    layer.bias.data.normal_()
    x = torch.randn(3, 2, 4 * 64)
    with torch.no_grad():
        out, exact = Int8BlockLinear(layer)(x), layer(x)
    assert out.shape == exact.shape == (3, 2, 4 * 48)
    assert 1e-4 < rel(out, exact) < 2e-2
    # block 2's output depends on block 2's input only
    x2 = x.clone()
    x2[..., 2 * 64:3 * 64] += 1.0
    with torch.no_grad():
        moved = Int8BlockLinear(layer)(x2) - out
    changed = moved.abs().amax(dim=(0, 1)).reshape(4, 48).amax(1)
    assert changed[2] > 0.1 and torch.all(changed[[0, 1, 3]] == 0)


def test_quantize_replaces_only_the_large_layers():
    net = torch.nn.Sequential(Linear(512, 256), torch.nn.SiLU(),
                              torch.nn.Sequential(BlockLinear(512, 1024, 4), Linear(1024, 8)))
    converted = quantize_int8_(net)
    assert isinstance(net[0], Int8Linear) and isinstance(net[2][0], Int8BlockLinear)
    assert type(net[2][1]) is Linear                        # 8k weights: not worth it
    assert converted == 512 * 256 + 512 * 1024 // 4
    with torch.device('meta'):
        elsewhere = torch.nn.Sequential(Linear(512, 256))
    with pytest.raises(ValueError, match='CPU'):
        quantize_int8_(elsewhere)


SPACE = {'proprio': Space((23,), 'float32')}
MID = {'model.deter': 512, 'model.hidden': 256, 'model.units': 256, 'model.blocks': 4,
       'model.actor_outscale': 1.0}


def test_low_precision_policy_acts_like_the_float32_one(tmp_path):
    cfg = make_config('debug', MID)
    exact = Policy(SPACE, 6, cfg, device='cpu', prior=False)
    exact.net.eval()
    lowp = Policy(SPACE, 6, cfg, device='cpu', prior=False)   # same seed: same weights
    lowp.net.eval()
    assert lowp.to_low_precision() > 1_000_000
    # fbgemm without VNNI rounds the layers' inputs to 7 bits (reduce_range), a step twice as coarse:
    # 0.030 on an AVX2-only CPU here, against under 0.02 with 8 bits (AVX512-VNNI)
    seven_bit_inputs = backend() == 'fbgemm' and not _has_vnni()
    deter_bound = 4e-2 if seven_bit_inputs else 2e-2
    rng = np.random.default_rng(0)
    ca, cb = exact.initial(1), lowp.initial(1)
    first = True
    for t in range(20):
        obs = {'proprio': rng.standard_normal((1, 23)).astype(np.float32), 'is_first': np.array([first])}
        first = False
        torch.manual_seed(t)
        ca, act_a, _ = exact.policy(ca, obs, 'eval')
        torch.manual_seed(t)
        cb, act_b, _ = lowp.policy(cb, obs, 'eval')
        if t == 0:  # the same state: the first deter is exactly zero (zero biases), actions differ a little
            assert np.abs(act_a - act_b).max() < 0.05 and np.abs(act_a).max() > 0.1
        if t == 1:  # one step on from nearly the same state
            assert 1e-5 < rel(cb['deter'], ca['deter']) < deter_bound
            assert np.abs(act_a - act_b).max() < 0.05
    # the sampled latents may part ways over time, the recurrent state must not blow up
    assert torch.isfinite(cb['deter']).all() and np.isfinite(act_b).all()

    # an export loaded for low-precision CPU acting
    agent = Agent(SPACE, 6, cfg, device='cpu')
    export = agent.export_policy(tmp_path / 'policy.safetensors')
    policy = load_policy(export, device='cpu', low_precision=True)
    assert policy.low_precision and any(isinstance(m, Int8BlockLinear) for m in policy.net.modules())
    assert not load_policy(export, device='cpu').low_precision
    # what the policy node builds from its parameters (agent:=dreamer, cpu_low_precision)
    from regolith_policy.agents import make_agent
    assert make_agent('dreamer', 6, str(export), low_precision=True).policy.int8_weights > 1_000_000
    assert make_agent('dreamer', 6, str(export)).policy.int8_weights == 0


VISUAL = {'proprio': Space((23,), 'float32'), 'depth0': Space((16, 16, 1), 'uint8')}


def _rollout_traced_and_eager(policy, space, steps=8, batch=2, seed=1):
    """Steps `policy.policy` (traced) and the eager step side by side from the same seeds; asserts
    they agree to the last bit."""
    rng = np.random.default_rng(seed)
    traced, eager = policy.initial(batch), policy.initial(batch)
    for t in range(steps):
        obs = {'proprio': rng.standard_normal((batch, 23)).astype(np.float32),
               'is_first': np.array([t == 0, t == 5][:batch])}
        if 'depth0' in space:
            obs['depth0'] = rng.integers(0, 256, (batch, 16, 16, 1), np.uint8)
        mode = 'train' if t % 2 else 'eval'
        torch.manual_seed(t)
        traced, act_traced, _ = policy.policy(traced, obs, mode)
        torch.manual_seed(t)
        with torch.inference_mode():
            new = policy._policy_step(eager, policy.obs_to_tensors(obs), mode == 'train')
        packed = new.pop('packed').numpy()
        eager = new
        assert np.array_equal(act_traced, packed[:, :6]), t
        for k in ('deter', 'stoch'):
            assert torch.equal(traced[k], eager[k]), (t, k)


@pytest.mark.parametrize('space', [SPACE, VISUAL], ids=['proprio', 'visual'])
def test_traced_low_precision_step_is_the_eager_one(kernel, space):
    """The low-precision policy acts through a TorchScript trace of its step; the trace must run
    the same operations as the eager step (bf16 autocast of the convolutions included, on CPUs
    that have it), random draws and episode resets included: equal to the last bit."""
    cfg = make_config('debug', MID)
    policy = Policy(space, 6, cfg, device='cpu', prior=False)
    policy.net.eval()
    policy.to_low_precision()
    if 'depth0' in space:
        assert policy._cpu_bf16 == torch.ops.mkldnn._is_mkldnn_bf16_supported()
    _rollout_traced_and_eager(policy, space)
    _rollout_traced_and_eager(policy, space, steps=2, batch=1)     # another batch size: its own traces
    traces = {k: v for k, v in policy._graphs.items() if k[0] == 'trace'}
    assert len(traces) == 4 and all(v is not None for v in traces.values())   # 2 modes x 2 batch sizes


def test_low_precision_policy_acts_eagerly_where_tracing_fails(monkeypatch):
    cfg = make_config('debug', MID)
    policy = Policy(SPACE, 6, cfg, device='cpu', prior=False)
    policy.net.eval()
    policy.to_low_precision()

    real_trace = torch.jit.trace

    def tracer_warns(module, inputs, **kw):   # what data-dependent Python control flow makes it do
        warnings.warn('Converting a tensor to a Python boolean might cause the trace to be incorrect',
                      torch.jit.TracerWarning, stacklevel=2)
        return real_trace(module, inputs, **kw)

    monkeypatch.setattr(torch.jit, 'trace', tracer_warns)
    with pytest.warns(RuntimeWarning, match='tracing its step failed, acting eagerly'):
        _rollout_traced_and_eager(policy, SPACE, steps=2)
    assert all(v is None for k, v in policy._graphs.items() if k[0] == 'trace')
