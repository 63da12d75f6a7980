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
float64 (the operands' dtype).  What is left to ATen (element-wise ops, the losses' reductions,
the random normals): ``paper/decisions.md``.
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


def _transposed(layer: "PortableLinear", cached: bool) -> np.ndarray:
    """The layer's ``Wᵀ`` as a C-contiguous array.  ``cached``: copied again only after the weight
    changed (its ``_version``, which every in-place torch op on it counts — an optimizer step, a
    ``load_state_dict``).  Writes through ``.data`` are not counted (SB3's Polyak update of the
    target networks), so without gradients — the target networks, acting — it is copied afresh."""
    W = layer.weight
    d = layer.__dict__
    key = (W.data_ptr(), W._version, W.dtype, tuple(W.shape))
    if cached and d.get("_wt_key") == key:
        return d["_wt"]
    Wn = W.detach().numpy()
    Wt = d.get("_wt")
    if Wt is None or Wt.shape != Wn.shape[::-1] or Wt.dtype != Wn.dtype:
        Wt = np.empty(Wn.shape[::-1], Wn.dtype)
    np.copyto(Wt, Wn.T)
    d["_wt"], d["_wt_key"] = Wt, (key if cached else None)
    return Wt


def _forward(x2: torch.Tensor, Wt: np.ndarray, b: torch.Tensor | None) -> torch.Tensor:
    """``x2 @ Wᵀ (+ b)`` for a 2-D ``x2`` with unit column stride, as a new tensor."""
    y = np.empty((x2.shape[0], Wt.shape[1]), Wt.dtype)
    gemm(x2.detach().numpy(), Wt, y)
    out = torch.from_numpy(y)
    if b is not None:
        out.add_(b.detach())
    return out


def _forward_row(x2: torch.Tensor, W: torch.Tensor, b: torch.Tensor | None) -> torch.Tensor:
    """The same for one row ``x2`` (1, K): ``yᵀ = W @ x2ᵀ`` (the same element chains; both
    transposes are reshapes), so acting copies no weight."""
    N, K = W.shape
    xn = x2.detach().numpy()
    y = np.empty((N, 1), xn.dtype)
    gemm(W.detach().numpy(), xn.reshape(K, 1), y)
    out = torch.from_numpy(y.reshape(1, N))
    if b is not None:
        out.add_(b.detach())
    return out


class _LinearFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x2, W, b, Wt):          # Wt: W's transposed copy (numpy; not differentiated)
        ctx.save_for_backward(x2, W)
        ctx.has_bias = b is not None
        return _forward(x2, Wt, b)

    @staticmethod
    def backward(ctx, gy):
        x2, W = ctx.saved_tensors
        need_x, need_W = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        need_b = ctx.has_bias and ctx.needs_input_grad[2]
        if gy.dim() != 2 or (gy.shape[1] > 1 and gy.stride(1) != 1):
            gy = gy.contiguous()
        gyn = gy.numpy()
        M, N = gyn.shape
        K = W.shape[1]
        dt = gyn.dtype
        gx = np.empty((M, K) if need_x else (0, 0), dt)
        gW = np.empty((N, K) if need_W else (0, 0), dt)
        gb = np.empty((1, N) if need_b else (0, 0), dt)
        _backward(gyn, W.detach().numpy(), x2.detach().numpy(), _ones(M, dt), gx, gW, gb, need_x, need_W, need_b)
        return (torch.from_numpy(gx) if need_x else None, torch.from_numpy(gW) if need_W else None,
                torch.from_numpy(gb[0]) if need_b else None, None)


def linear(layer: torch.nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """``layer(x)`` with the portable products (any leading dimensions)."""
    W, b = layer.weight, layer.bias
    if x.dtype != W.dtype or x.device.type != "cpu" or W.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"PortableLinear: {W.dtype} CPU weights need a {W.dtype} CPU input, got {x.dtype} on "
                        f"{x.device}")
    lead = x.shape[:-1]
    x2 = x.reshape(-1, x.shape[-1]) if x.dim() != 2 else x
    if x2.shape[1] > 1 and x2.stride(1) != 1:
        x2 = x2.contiguous()
    if torch.is_grad_enabled() and (x2.requires_grad or W.requires_grad or (b is not None and b.requires_grad)):
        y = _LinearFunction.apply(x2, W, b, _transposed(layer, cached=True))
    elif x2.shape[0] == 1:
        y = _forward_row(x2, W, b)
    else:
        y = _forward(x2, _transposed(layer, cached=False), b)
    return y if x.dim() == 2 else y.reshape(*lead, W.shape[0])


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
