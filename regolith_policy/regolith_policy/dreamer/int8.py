"""Int8 linear layers for acting on a CPU.

A deployed step (encoder, RSSM posterior step, actor) at batch 1 multiplies vectors by ~54M weights
(the paper_proprio preset): it streams the weights from memory once per step, so its time is set by
their bytes, not by arithmetic. Storing them as int8 with one scale per output channel (symmetric,
round to nearest) moves a quarter of the float32 bytes. Two kernels, the faster where it exists:

- "fbgemm" (PyTorch's x86 quantized engine, `torch.ops.quantized.linear_dynamic`): each call
  quantizes its input to uint8 with one affine scale for the whole input (min/max, round to
  nearest), multiplies in integers with int32 accumulation and rescales to float32. On CPUs with
  VNNI the products cannot saturate, so the full 8 bits are used; elsewhere the inputs get 7
  (`reduce_range`), as fbgemm requires there, which doubles their rounding error. The project's
  2-core machine varies between sessions (benchmarks/bench_dreamer.py --device cpu):
  - with AVX512-VNNI (dreamer_cpu.json): 1.75x faster than the kernel below on a 4096 x 4096
    layer; the paper_proprio step takes 4.5 ms with it (float32: 9.0 ms);
  - an AVX2-only EPYC (dreamer_cpu_epyc_avx2.json): 0.55 against 1.19 ms on that layer (relative
    error 2.0e-2 against 9.2e-3); paper_proprio 5.4 ms (float32: 10.4 ms).
  These two step times are of the step run eagerly. A low-precision Policy now replays its step
  from a TorchScript trace (Policy._traced_step; the layers hold their prepacked weights as
  TorchScript objects so that they trace): on an AVX512-VNNI/BF16 EPYC (dreamer_cpu_epyc_avx512.json)
  paper_proprio 4.2-4.8 ms against 6.0-6.1 ms eagerly, of which 2.1 ms are these matrix products
  (torch.profiler, `profile_low_precision` there; 54 MB of int8 weights read per step, ~25 GB/s).
  PyTorch marks this eager quantization API deprecated (torch 2.13 still ships it and the project
  pins 2.13); without it the layers fall back to:
- "int8pack" (`torch._weight_int8pack_mm`, the kernel gpt-fast and torchao's int8 weight-only mode
  use): bf16 activations, float32 accumulation.

Precision: a weight's rounding error is at most half a step, max|w_row| / 254, about 0.4% of a
row's largest weight; the input's rounding (uint8 over its range, or bf16) adds relative errors of
the same order, so outputs carry relative errors of 1e-3 to 1e-2, like the bf16 autocast the policy
runs under on CUDA (tests/test_int8.py bounds the layer error against independent computations and
a rolled-out policy's drift against float32). Only for acting: the layers hold no gradients, and
training keeps float32 weights.
"""

from __future__ import annotations

import functools
import warnings

import torch
import torch.nn as nn

from .networks import BlockLinear


@functools.cache
def backend() -> str | None:
    """The int8 kernel this PyTorch build and CPU have: "fbgemm", "int8pack" or None."""
    try:
        if ('x86' in torch.backends.quantized.supported_engines
                or 'fbgemm' in torch.backends.quantized.supported_engines):
            _fbgemm_linear(torch.zeros(1, 64), _fbgemm_pack(torch.zeros(8, 64), None), True)
            return 'fbgemm'
    except (RuntimeError, NotImplementedError, AttributeError):
        pass
    if hasattr(torch, '_weight_int8pack_mm'):
        try:
            _int8_mm(torch.zeros(1, 64), torch.zeros(8, 64, dtype=torch.int8), torch.ones(8, dtype=torch.bfloat16))
            return 'int8pack'
        except (RuntimeError, NotImplementedError):
            pass
    return None


@functools.cache
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags (/proc/cpuinfo; empty where there is none): which int8 and bf16
    kernels run, and so the CPU figures (bench_dreamer.py records them)."""
    try:
        with open('/proc/cpuinfo') as f:
            return frozenset(next((line for line in f if line.startswith('flags')), '').split())
    except OSError:
        return frozenset()


def _has_vnni() -> bool:
    """Whether fbgemm's uint8 x int8 products accumulate without saturating (VNNI instructions)."""
    return bool({'avx512_vnni', 'avx_vnni'} & cpu_flags())


def _fbgemm_pack(weight: torch.Tensor, bias: torch.Tensor | None):
    """One (N, K) weight quantized per output channel and prepacked for fbgemm's dynamic int8 linear
    (a TorchScript object, so a module holding it can be traced)."""
    w = weight.detach().float()
    scale = (w.abs().amax(dim=1).clamp(min=1e-30) / 127.0).double()
    with warnings.catch_warnings():  # the eager quantization API's deprecation notices
        warnings.simplefilter('ignore')
        q = torch.quantize_per_channel(w, scale, torch.zeros(w.shape[0], dtype=torch.int64), 0, torch.qint8)
        return torch.ops.quantized.linear_prepack(q, None if bias is None else bias.detach().float())


def _fbgemm_linear(x: torch.Tensor, packed, reduce_range: bool) -> torch.Tensor:
    """(M, K) -> (M, N) float32."""
    return torch.ops.quantized.linear_dynamic(x.float().contiguous(), packed, reduce_range)


def _quantize_rows(weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, K) float -> int8 (N, K') (K' = K padded, see _int8_mm) and bf16 scales (N,) with
    weight ~ q * scale per row."""
    w = weight.detach().float()
    # the kernel takes bf16 scales: round to the grid of the scale it will use
    scale = (w.abs().amax(dim=1).clamp(min=1e-30) / 127.0).to(torch.bfloat16)
    q = torch.round(w / scale.float()[:, None]).clamp(-127, 127).to(torch.int8)
    return _pad_k(q).contiguous(), scale


# The kernel's multi-row path reads past the end of rows whose length is not a multiple of 16
# (torch 2.13: a segfault for M > 1, K = 300); weights are stored padded to that, with zeros.
_K_ALIGN = 16


def _pad_k(t: torch.Tensor) -> torch.Tensor:
    extra = -t.shape[-1] % _K_ALIGN
    return torch.nn.functional.pad(t, (0, extra)) if extra else t


def _int8_mm(x: torch.Tensor, q: torch.Tensor, scale: torch.Tensor, pad: int = 0) -> torch.Tensor:
    """(M, K) activations times int8 weights (N, K + pad) -> (M, N) bf16, K + pad = K rounded up
    to _K_ALIGN (the padded weight columns are zero). `pad` is a plain int, not read off the
    shapes: a branch on a traced shape would make torch.jit.trace warn (Policy._trace)."""
    x = x.to(torch.bfloat16)
    if pad:
        x = torch.nn.functional.pad(x, (0, pad))
    return torch._weight_int8pack_mm(x.contiguous(), q, scale)


class Int8Linear(nn.Module):
    """A linear layer y = x W^T + b from its float weight (N, K) and bias (N,), with the weight
    stored as int8 (per output channel scales); output in the input's dtype. Traceable with
    torch.jit.trace (the fbgemm weights are a TorchScript object held by the module)."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor | None = None):
        super().__init__()
        self.out_features, self.in_features = weight.shape
        bias = bias.detach().float() if bias is not None else torch.zeros(self.out_features)
        self.kernel = backend()
        if self.kernel == 'fbgemm':
            self.packed = _fbgemm_pack(weight, bias)
            self.reduce_range = not _has_vnni()
        else:
            q, scale = _quantize_rows(weight)
            self.k_pad = q.shape[-1] - self.in_features
            self.register_buffer('q', q)
            self.register_buffer('scale', scale)
            self.register_buffer('bias', bias.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        x2 = x.reshape(-1, self.in_features)
        if self.kernel == 'fbgemm':
            y = _fbgemm_linear(x2, self.packed, self.reduce_range)
        else:
            y = _int8_mm(x2, self.q, self.scale, self.k_pad).float() + self.bias
        return y.reshape(*lead, self.out_features).to(x.dtype)


class Int8BlockLinear(nn.Module):
    """BlockLinear with each block's (I, O) matrix as an Int8Linear of weight (O, I)."""

    def __init__(self, layer: BlockLinear):
        super().__init__()
        G, _, block_out = layer.weight.shape
        bias = layer.bias.detach().float().reshape(G, block_out)
        self.block_layers = nn.ModuleList(Int8Linear(layer.weight[g].t(), bias[g]) for g in range(G))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        xs = x.reshape(-1, len(self.block_layers), x.shape[-1] // len(self.block_layers))
        y = torch.cat([block(xs[:, g]) for g, block in enumerate(self.block_layers)], -1)
        return y.reshape(*lead, -1)


def available() -> bool:
    """Whether this PyTorch build has a CPU int8 kernel (backend())."""
    return backend() is not None


def quantize_int8_(module: nn.Module, min_params: int = 65_536) -> int:
    """Replace, in place, every linear and block-linear layer of at least `min_params` weights by
    its int8 counterpart (small layers gain nothing); returns how many weights were converted.
    The module must be on the CPU."""
    if any(p.device.type != 'cpu' for p in module.parameters()):
        raise ValueError('int8 weight-only layers are for acting on a CPU; the module is not on the CPU')
    if not available():
        raise RuntimeError('this PyTorch build has no CPU int8 linear kernel (fbgemm or torch._weight_int8pack_mm)')
    converted = 0
    for name, child in list(module.named_children()):
        if isinstance(child, BlockLinear) and child.weight.numel() >= min_params:
            setattr(module, name, Int8BlockLinear(child))
            converted += child.weight.numel()
        elif isinstance(child, nn.Linear) and child.weight.numel() >= min_params:
            setattr(module, name, Int8Linear(child.weight, child.bias))
            converted += child.weight.numel()
        else:
            converted += quantize_int8_(child, min_params)
    return converted
