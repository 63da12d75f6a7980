"""Matrix products that give the same bits on every x86-64 CPU: ``gemm(A, B, C)``, ``C = A @ B``.

Why: BLAS libraries choose their kernels by CPU model (MKL takes another code path on an Intel
Xeon with AVX-512 than on an AMD CPU; OpenBLAS one per core type), and each kernel sums a dot
product in its own order.  A learning run amplifies the last-bit differences: the same DDPG
configuration and seed trained on two CPU models ended with offset/ε 0.97 and 0.78.  The
learners' products go through this kernel instead, so their training is a function of the code
and the seed only (``paper/decisions.md``, "Numbers that do not depend on the CPU").

The semantics, which every code path below implements exactly: each element is one fused
multiply–add chain over k in ascending order, starting from zero,

    C[i, j] = fma(A[i, K−1], B[K−1, j], … fma(A[i, 1], B[1, j], fma(A[i, 0], B[0, j], 0)) …)

with IEEE ``fma`` (one rounding per step; LLVM's ``llvm.fma`` intrinsic, which is one
instruction on a CPU with FMA and the correctly rounded libm ``fma`` elsewhere).  No element's
chain is ever split, reordered or shared between lanes, so the tiling, the vector width, the
instruction set and the memory layout of the operands cannot change a result — only its speed.
(Since ``fma(a, b, c) = fma(b, a, c)`` exactly, ``(A @ B)ᵀ`` computed as ``Bᵀ @ Aᵀ`` gives the
same bits, which the DDPG update uses for its products with a transposed weight.)

How: the element chains are computed in register tiles of 6 rows × 16 columns (two 8-lane
vectors per row; twelve accumulators, which fit the 16 vector registers of AVX2), the columns in
panels of 16 so a panel of ``B`` stays in the L1 cache across all rows; narrower tiles (8, 4, 1
columns; 2 and 1 rows) finish the edges.  The tile is written as LLVM IR (``_tile``): numba's
scalar code for a hand-unrolled tile was not vectorised (20× slower than MKL).  Measured in
``python -m bench perf`` (``dense_products``) against ``torch.mm`` side by side.

``B`` and ``C`` must have unit column stride (C-contiguous rows, or row views of such arrays);
``A`` may have any strides (a transposed view is fine: it is read one element at a time).
float32 and float64.
"""
from __future__ import annotations

import os


def _wide_vectors() -> None:
    """Ask numba for 512-bit vectors on an x86 CPU with AVX-512 (the element-wise DDPG kernels
    benefit; ``controllers/ddpg/kernels.py``).  LLVM's tuning for recent x86 CPUs prefers 256-bit
    vectors; ``-prefer-256-bit`` lifts that.  Without re-association a vector width cannot change a
    rounding, so it is a speed setting only.  Must run before numba compiles or loads anything in
    this process (numba reads the variable when it is imported); an explicit
    ``NUMBA_CPU_FEATURES`` or ``NUMBA_CPU_NAME`` wins."""
    if "NUMBA_CPU_FEATURES" in os.environ or "NUMBA_CPU_NAME" in os.environ:
        return      # the user chose (e.g. NUMBA_CPU_NAME=generic for a portable cache)
    try:
        import llvmlite.binding as ll
        features = ll.get_host_cpu_features()
    except (ImportError, RuntimeError):
        return
    if features.get("avx512f", False):
        os.environ["NUMBA_CPU_FEATURES"] = features.flatten() + ",-prefer-256-bit"


_wide_vectors()

import numpy as np  # noqa: E402
from llvmlite import ir  # noqa: E402
from numba import njit, types  # noqa: E402
from numba.core import cgutils  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

__all__ = ["gemm", "gemm_nt", "transpose", "matmul", "fma", "reference_gemm"]

_I32, _I64 = ir.IntType(32), ir.IntType(64)


def _fma_function(builder: ir.IRBuilder, ty: ir.Type, width: int, lanes: int):
    """``llvm.fma`` for ``lanes`` floats of ``width`` bits (a scalar for one lane)."""
    name = f"llvm.fma.v{lanes}f{width}" if lanes > 1 else f"llvm.fma.f{width}"
    return cgutils.get_or_insert_function(builder.module, ir.FunctionType(ty, [ty, ty, ty]), name)


@intrinsic
def fma(typingctx, a, b, c):
    """``a·b + c`` with one rounding (IEEE fused multiply–add), for float32 or float64 scalars."""
    if not (isinstance(a, types.Float) and a == b == c):
        return None

    def codegen(context, builder, signature, args):
        ty = context.get_value_type(a)
        return builder.call(_fma_function(builder, ty, a.bitwidth, 1), args)
    return a(a, b, c), codegen


def _tile(rows: int, vectors: int, lanes: int):
    """An intrinsic ``tile(A, B, C, i, j)``: ``C[i:i+rows, j:j+vectors·lanes]`` by the element
    chains of the module docstring, accumulated in ``rows × vectors`` registers of ``lanes``."""

    @intrinsic
    def tile(typingctx, A, B, C, i, j):
        sig = types.void(A, B, C, i, j)

        def codegen(context, builder, signature, args):
            At, Bt, Ct = signature.args[:3]
            a, b, c = (context.make_array(t)(context, builder, v) for t, v in zip((At, Bt, Ct), args[:3]))
            i, j = args[3], args[4]
            ft = context.get_data_type(At.dtype)
            size = context.get_abi_sizeof(ft)
            vt = ir.VectorType(ft, lanes) if lanes > 1 else ft
            fn = _fma_function(builder, vt, At.dtype.bitwidth, lanes)
            a_row, a_col = cgutils.unpack_tuple(builder, a.strides, 2)   # bytes
            b_row = cgutils.unpack_tuple(builder, b.strides, 2)[0]
            c_row = cgutils.unpack_tuple(builder, c.strides, 2)[0]
            depth = cgutils.unpack_tuple(builder, a.shape, 2)[1]
            byte_ptr = ir.IntType(8).as_pointer()
            pa, pb, pc = (builder.bitcast(x.data, byte_ptr) for x in (a, b, c))

            def at(base, offset, ty):
                return builder.bitcast(builder.gep(base, [offset]), ty.as_pointer())

            def const(n):
                return ir.Constant(_I64, n)

            acc = [cgutils.alloca_once_value(builder, ir.Constant(vt, None)) for _ in range(rows * vectors)]
            col = builder.mul(j, const(size))
            with cgutils.for_range(builder, depth) as loop:
                k = loop.index
                b_at = builder.add(builder.mul(k, b_row), col)
                bv = [builder.load(at(pb, builder.add(b_at, const(v * lanes * size)), vt), align=size)
                      for v in range(vectors)]
                a_k = builder.mul(k, a_col)
                for r in range(rows):
                    s = builder.load(at(pa, builder.add(builder.mul(builder.add(i, const(r)), a_row), a_k), ft),
                                     align=size)
                    if lanes > 1:   # broadcast A[i + r, k] to every lane
                        undef = ir.Constant(vt, ir.Undefined)
                        s = builder.shuffle_vector(builder.insert_element(undef, s, ir.Constant(_I32, 0)), undef,
                                                   ir.Constant(ir.VectorType(_I32, lanes), [0] * lanes))
                    for v in range(vectors):
                        p = acc[r * vectors + v]
                        builder.store(builder.call(fn, [s, bv[v], builder.load(p)]), p)
            for r in range(rows):
                c_at = builder.add(builder.mul(builder.add(i, const(r)), c_row), col)
                for v in range(vectors):
                    builder.store(builder.load(acc[r * vectors + v]),
                                  at(pc, builder.add(c_at, const(v * lanes * size)), vt), align=size)
            return context.get_dummy_value()
        return sig, codegen
    return tile


_R, _W = 6, 16                                            # the main tile: 6 rows × 2 vectors of 8
_t6x16, _t2x16, _t1x16 = _tile(6, 2, 8), _tile(2, 2, 8), _tile(1, 2, 8)
_t6x8, _t1x8 = _tile(6, 1, 8), _tile(1, 1, 8)
_t6x4, _t1x4 = _tile(6, 1, 4), _tile(1, 1, 4)
_t6x1, _t1x1 = _tile(6, 1, 1), _tile(1, 1, 1)


@njit(cache=True, nogil=True, boundscheck=False)
def gemm(A, B, C):
    """``C[:] = A @ B`` (A (M, K), B (K, N), C (M, N), one dtype) with the module's semantics."""
    M, K = A.shape
    N = B.shape[1]
    if B.shape[0] != K or C.shape[0] != M or C.shape[1] != N:
        raise ValueError("gemm: shapes do not match (A (M, K), B (K, N), C (M, N))")
    if N > 1 and ((K > 0 and B.strides[1] != B.itemsize) or (M > 0 and C.strides[1] != C.itemsize)):
        raise ValueError("gemm: B and C need unit column stride")
    j = 0
    while j + _W <= N:
        i = 0
        while i + _R <= M:
            _t6x16(A, B, C, i, j)
            i += _R
        while i + 2 <= M:
            _t2x16(A, B, C, i, j)
            i += 2
        while i < M:
            _t1x16(A, B, C, i, j)
            i += 1
        j += _W
    while j + 8 <= N:
        i = 0
        while i + _R <= M:
            _t6x8(A, B, C, i, j)
            i += _R
        while i < M:
            _t1x8(A, B, C, i, j)
            i += 1
        j += 8
    while j + 4 <= N:
        i = 0
        while i + _R <= M:
            _t6x4(A, B, C, i, j)
            i += _R
        while i < M:
            _t1x4(A, B, C, i, j)
            i += 1
        j += 4
    while j < N:
        i = 0
        while i + _R <= M:
            _t6x1(A, B, C, i, j)
            i += _R
        while i < M:
            _t1x1(A, B, C, i, j)
            i += 1
        j += 1


@njit(cache=True, nogil=True, boundscheck=False)
def transpose(src, dst):
    """``dst[:] = src.T`` in 8 × 8 blocks (a strided copy element by element is ≈ 3× slower)."""
    M, N = src.shape
    for i0 in range(0, M, 8):
        i1 = min(i0 + 8, M)
        for j0 in range(0, N, 8):
            j1 = min(j0 + 8, N)
            for i in range(i0, i1):
                for j in range(j0, j1):
                    dst[j, i] = src[i, j]


@njit(cache=True, nogil=True, boundscheck=False)
def gemm_nt(A, W, C, At, Ct):
    """``C[:] = A @ W.T`` for a C-contiguous ``W`` (N, K) — the product with a transposed weight —
    as ``(W @ Aᵀ)ᵀ``, which has the same element chains (``fma`` is symmetric in its factors):
    ``At`` (K, M) and ``Ct`` (N, M) are scratch arrays."""
    transpose(A, At)
    gemm(W, At, Ct)
    transpose(Ct, C)


@njit(cache=True, nogil=True, boundscheck=False)
def reference_gemm(A, B, C):
    """The semantics written as plain loops (one scalar chain per element): the tests compare
    ``gemm`` with it bit for bit."""
    M, K = A.shape
    N = B.shape[1]
    zero = np.zeros(1, C.dtype)
    for i in range(M):
        for j in range(N):
            acc = zero[0]
            for k in range(K):
                acc = fma(A[i, k], B[k, j], acc)
            C[i, j] = acc


def matmul(A: np.ndarray, B: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``A @ B`` for 2-D float arrays with :func:`gemm`'s semantics; ``B`` is copied to a
    C-contiguous array if its columns are strided (``out`` likewise, then copied back)."""
    A, B = np.asarray(A), np.asarray(B)
    if A.ndim != 2 or B.ndim != 2 or A.dtype != B.dtype or A.dtype not in (np.float32, np.float64):
        raise ValueError(f"matmul: 2-D float32/float64 operands of one dtype, got {A.dtype}{A.shape} and "
                         f"{B.dtype}{B.shape}")
    if B.shape[1] > 1 and B.strides[1] != B.itemsize:
        B = np.ascontiguousarray(B)
    if out is None:
        out = np.empty((A.shape[0], B.shape[1]), A.dtype)
    if out.shape[1] > 1 and out.strides[1] != out.itemsize:
        tmp = np.empty(out.shape, out.dtype)
        gemm(A, B, tmp)
        out[...] = tmp
        return out
    gemm(A, B, out)
    return out
