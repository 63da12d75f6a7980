"""SB3's linear layers with products that give the same bits on every x86-64 CPU.

Why: ``torch.nn.Linear`` runs its products on MKL, which picks its kernel — and so the order in
which it sums each dot product — by CPU model (an AVX-512 path on an Intel Xeon, an AVX2 path on
an AMD CPU); a learning run amplifies the last-bit differences.  ``portable(model)`` turns every
``nn.Linear`` of an SB3 model's policy (actor, critics, their targets) into a
:class:`PortableLinear` after the model is built — ``m.__class__`` is swapped, so the parameters,
their optimizers and the state dict stay what they are, and a saved model loads as plain SB3.

What the layer computes (``controllers/matmul.py``: one fused multiply–add chain per element in
ascending k, from zero):

* forward ``y = x @ Wᵀ + b``: ``gemm(x, Wᵀ)`` with ``Wᵀ`` a C-contiguous copy of the weight that
  is kept until the weight changes (its ``_version``: SB3 reads a weight several times between
  two optimizer steps, and the single-sample products of acting need no transposes at all), then
  ``b`` added (one rounding, as in the definition of the product then the sum);
* backward ``∂x = ∂y @ W``, ``∂W = ∂yᵀ @ x``, ``∂b = 1ᵀ @ ∂y`` — the bias gradient's sum over the
  batch is a product too, so its order is fixed as well — in one compiled call.

Without gradients (target networks, acting) the autograd function is skipped.  float32 and
float64 (the operands' dtype).

What is left to ATen, whose CPU kernels are compiled once per capability (``default``, AVX2,
AVX-512) and chosen by the CPU: the element-wise ops (ReLU and the minima are exact; tanh and its
gradient, SAC's exp/log, Adam's and the Polyak update's arithmetic are not, and their vectorised
loops leave a different scalar tail at 8 and 16 lanes) and two places that are known to differ
between capabilities — ``Tensor.normal_`` on ≥ 16 float32 values (TD3's target-policy noise,
SAC's reparameterised sample: the AVX2 build draws with 8-lane Sleef log/cos, the other builds
with scalar libm; measured here, ``ATEN_CPU_CAPABILITY=default`` against AVX2: other bits) and
SAC's entropy-coefficient gradient, a 256-element sum (ATen's vectorised sum: another order at
16 lanes).  Running ATen at ``ATEN_CPU_CAPABILITY=avx2`` on an AVX-512 CPU pins all of these to
the AVX2 build.  PPO/A2C also initialise with ``orthogonal_`` (a LAPACK QR, not routed).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numba import njit

from ..matmul import gemm

__all__ = ["PortableLinear", "portable", "linear"]


@njit(cache=True, nogil=True, boundscheck=False)
def _backward(gy, W, x, ones, gx, gW, gb, need_x, need_W, need_b):
    """``gx = gy @ W``, ``gW = gyᵀ @ x``, ``gb = 1ᵀ @ gy`` (those asked for), each by ``gemm``."""
    if need_x:
        gemm(gy, W, gx)
    if need_W:
        gemm(gy.T, x, gW)
    if need_b:
        gemm(ones, gy, gb)


_ONES: dict[tuple[int, Any], np.ndarray] = {}


def _ones(m: int, dtype: Any) -> np.ndarray:
    key = (m, dtype)
    got = _ONES.get(key)
    if got is None:
        got = _ONES[key] = np.ones((1, m), dtype)
    return got


def _views(layer: "PortableLinear") -> tuple[np.ndarray, np.ndarray | None]:
    """numpy views of the layer's weight and bias (they share the parameters' memory), made again
    only when a parameter's storage was replaced."""
    W, b = layer.weight, layer.bias
    key = (W.data_ptr(), None if b is None else b.data_ptr())
    got = layer.__dict__.get("_np")
    if got is None or got[0] != key:
        Wn = W.detach().numpy()
        if Wn.dtype not in (np.float32, np.float64) or Wn.ndim != 2:
            raise TypeError(f"PortableLinear: float32 or float64 weights, got {W.dtype}")
        got = layer.__dict__["_np"] = (key, Wn, None if b is None else b.detach().numpy())
    return got[1], got[2]


def _transposed(layer: "PortableLinear", Wn: np.ndarray, cached: bool) -> np.ndarray:
    """The layer's ``Wᵀ`` as a C-contiguous array.  ``cached``: copied again only after the weight
    changed (its ``_version``, which every in-place torch op on it counts — an optimizer step, a
    ``load_state_dict``).  Writes through ``.data`` are not counted (SB3's Polyak update of the
    target networks), so without gradients — the target networks, acting — it is copied afresh."""
    d = layer.__dict__
    key = (layer.weight._version, layer.weight.data_ptr()) if cached else None
    Wt = d.get("_wt")
    if cached and Wt is not None and d.get("_wt_key") == key:
        return Wt
    if Wt is None or Wt.shape != Wn.shape[::-1] or Wt.dtype != Wn.dtype:
        Wt = np.empty(Wn.shape[::-1], Wn.dtype)
    np.copyto(Wt, Wn.T)
    d["_wt"], d["_wt_key"] = Wt, key
    return Wt


def _forward(xn: np.ndarray, Wt: np.ndarray, bn: np.ndarray | None) -> torch.Tensor:
    """``xn @ Wᵀ (+ b)`` for a 2-D ``xn`` with unit column stride, as a new tensor."""
    y = np.empty((xn.shape[0], Wt.shape[1]), Wt.dtype)
    gemm(xn, Wt, y)
    if bn is not None:
        np.add(y, bn, out=y)
    return torch.from_numpy(y)


def _forward_row(xn: np.ndarray, Wn: np.ndarray, bn: np.ndarray | None) -> torch.Tensor:
    """The same for one row ``xn`` (1, K): ``yᵀ = W @ xnᵀ`` (the same element chains; both
    transposes are reshapes), so acting copies no weight."""
    N, K = Wn.shape
    y = np.empty((N, 1), xn.dtype)
    gemm(Wn, xn.reshape(K, 1), y)
    y = y.reshape(1, N)
    if bn is not None:
        np.add(y, bn, out=y)
    return torch.from_numpy(y)


class _LinearFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x2, W, b, views):       # views: (x2, W, b, Wᵀ) as numpy arrays (not differentiated)
        ctx.save_for_backward(x2, W)          # (autograd's check that neither changes before backward)
        ctx.views = views
        return _forward(views[0], views[3], views[2])

    @staticmethod
    def backward(ctx, gy):
        ctx.saved_tensors
        xn, Wn, bn, _ = ctx.views
        need_x, need_W = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        need_b = bn is not None and ctx.needs_input_grad[2]
        if gy.dim() != 2 or (gy.shape[1] > 1 and gy.stride(1) != 1):
            gy = gy.contiguous()
        gyn = gy.detach().numpy()
        M, N = gyn.shape
        K = Wn.shape[1]
        dt = gyn.dtype
        gx = np.empty((M, K) if need_x else (0, 0), dt)
        gW = np.empty((N, K) if need_W else (0, 0), dt)
        gb = np.empty((1, N) if need_b else (0, 0), dt)
        _backward(gyn, Wn, xn, _ones(M, dt), gx, gW, gb, need_x, need_W, need_b)
        return (torch.from_numpy(gx) if need_x else None, torch.from_numpy(gW) if need_W else None,
                torch.from_numpy(gb[0]) if need_b else None, None)


def linear(layer: torch.nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """``layer(x)`` with the portable products (any leading dimensions)."""
    W, b = layer.weight, layer.bias
    x2 = x if x.dim() == 2 else x.reshape(-1, x.shape[-1])
    if x2.shape[1] > 1 and x2.stride(1) != 1:
        x2 = x2.contiguous()
    Wn, bn = _views(layer)
    xn = x2.detach().numpy() if x2.requires_grad else x2.numpy()     # (a TypeError for a non-CPU tensor)
    if xn.dtype != Wn.dtype:
        raise TypeError(f"PortableLinear: {Wn.dtype} weights need a {Wn.dtype} input, got {xn.dtype}")
    if torch.is_grad_enabled() and (x2.requires_grad or W.requires_grad or (b is not None and b.requires_grad)):
        y = _LinearFunction.apply(x2, W, b, (xn, Wn, bn, _transposed(layer, Wn, cached=True)))
    elif xn.shape[0] == 1:
        y = _forward_row(xn, Wn, bn)
    else:
        y = _forward(xn, _transposed(layer, Wn, cached=False), bn)
    return y if x.dim() == 2 else y.reshape(*x.shape[:-1], W.shape[0])


class PortableLinear(torch.nn.Linear):
    """``nn.Linear`` with the portable products (module docstring); same parameters and state."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(self, x)


def portable(module: torch.nn.Module) -> int:
    """Turn every ``nn.Linear`` (exactly that class) under ``module`` into a :class:`PortableLinear`
    in place; returns how many."""
    n = 0
    for m in module.modules():
        if type(m) is torch.nn.Linear:
            m.__class__ = PortableLinear
            n += 1
    return n
