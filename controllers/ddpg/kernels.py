"""Fused element-wise kernels of the fast DDPG update (numba), one per stretch between two GEMMs.

``fast.FastDDPG`` runs the nine large matrix products of an update with ``controllers.matmul`` into
preallocated buffers and everything between them with these kernels: a first layer from the
few state inputs, batch norm in its three modes, ReLU and its backward, the output heads, eq. 21,
batch norm's backward, Adam and the soft update.  Each kernel is one pass over data that is
still in cache.  The PyTorch ops they replace cost ≈ 5–40 µs each here (dispatch, allocation,
kernels tuned for large tensors); a numba call costs ≈ 0.4 µs.  Why numba: these are plain
loops over arrays of a few thousand numbers, which numba compiles to vectorised machine code;
``cache=True`` keeps the compiled code on disk between processes.

Conventions: arrays are numpy views of the flat torch tensors (see ``fast.py``); 2-D
activations are (batch B, units); a weight ``W`` is stored (in, out) and, where the layer has a
bias, the bias is its last row.  Exact constants are written as ``np.float32`` literals and all
other scalars arrive as arguments of the arrays' dtype, so the same source compiles for float32
(training) and float64 (the exactness tests) without silent promotion.

Batch-norm semantics are those of ``networks.batch_norm``: mode 0 ``"train"`` = batch statistics
(biased variance) and running statistics updated with the unbiased variance; 1 ``"batch"`` =
batch statistics, running statistics untouched; 2 ``"eval"`` = running statistics.

No ``fastmath``: with re-association or FMA contraction allowed, LLVM vectorises a loop
differently for contiguous and strided arrays, so the rounding — and with it a whole DDPG
training run — depended on which specialisations numba happened to have compiled or cached
(a cold cache gave other results than a warm one).  IEEE arithmetic keeps every run identical;
the loops are written so that the long ones vectorise anyway (the reduced index is the outer one).

512-bit vectors: LLVM's tuning for this CPU family prefers 256-bit vectors; on a CPU with
AVX-512 the kernels are compiled with ``-prefer-256-bit`` (``controllers.matmul._wide_vectors``), i.e. with zmm
registers.  Without re-association the vector width cannot change a rounding, so the results are
bit-identical either way (``tests/test_ddpg.py`` checks a training run against its cached result);
it is a speed setting only.  An explicit ``NUMBA_CPU_FEATURES`` or ``NUMBA_CPU_NAME`` wins.
"""
from __future__ import annotations

import numpy as np

from .. import matmul as _matmul  # noqa: F401  (before numba: it sets numba's vector width, see there)
from numba import njit  # noqa: E402

__all__ = ["TRAIN", "BATCH", "EVAL", "lin_bn_relu", "bn_relu_head", "target_value", "critic_head_backward",
           "relu_bn_backward", "relu_bn_backward_lin", "actor_head_backward", "adam_lerp", "lerp"]

TRAIN, BATCH, EVAL = 0, 1, 2

_jit = njit(cache=True, fastmath=False, nogil=True, boundscheck=False, error_model="numpy")
_0 = np.float32(0.0)
_1 = np.float32(1.0)


_L = 16  # partial sums of _dot


@_jit
def _dot(x, y, part):
    """``Σ x[j]·y[j]`` in a fixed order — 16 interleaved partial sums, then their sum — which
    vectorises without re-association and rounds the same for any memory layout."""
    n = x.shape[0]
    m = n - n % _L
    for l in range(_L):
        part[l] = _0
    for j in range(0, m, _L):
        for l in range(_L):
            part[l] += x[j + l] * y[j + l]
    total = part[0]
    for l in range(1, _L):
        total += part[l]
    for j in range(m, n):
        total += x[j] * y[j]
    return total


@_jit
def _bn_forward_relu(z, gamma, beta, rm, rv, out, mu, var, inv, mode, eps, momentum, unbias):
    """``out[:, :C] = relu(BN(z))`` for z (B, C); statistics used go to mu, var, inv."""
    B, C = z.shape
    if mode == EVAL:
        for c in range(C):
            mu[c] = rm[c]
            var[c] = rv[c]
    else:
        for c in range(C):
            mu[c] = _0
            var[c] = _0
        for i in range(B):
            for c in range(C):
                mu[c] += z[i, c]
        for c in range(C):
            mu[c] /= B
        for i in range(B):
            for c in range(C):
                d = z[i, c] - mu[c]
                var[c] += d * d
        for c in range(C):
            var[c] /= B
        if mode == TRAIN:
            for c in range(C):
                rm[c] += momentum * (mu[c] - rm[c])
                rv[c] += momentum * (var[c] * unbias - rv[c])
    for c in range(C):
        inv[c] = _1 / np.sqrt(var[c] + eps)
    for i in range(B):
        for c in range(C):
            out[i, c] = max((z[i, c] - mu[c]) * (inv[c] * gamma[c]) + beta[c], _0)


@_jit
def lin_bn_relu(s, W, gamma, beta, rm, rv, z, out, mu, var, inv, mode, eps, momentum, unbias):
    """First layer: ``z = s @ W`` (s (B, ns) with few inputs, W (ns, C)), then
    ``out[:, :C] = relu(BN(z))`` in ``mode``; ``unbias`` = B/(B − 1) for the running variance."""
    B, ns = s.shape
    C = W.shape[1]
    for i in range(B):
        for c in range(C):
            z[i, c] = s[i, 0] * W[0, c]
        for k in range(1, ns):
            sk = s[i, k]
            for c in range(C):
                z[i, c] += sk * W[k, c]
    _bn_forward_relu(z, gamma, beta, rm, rv, out, mu, var, inv, mode, eps, momentum, unbias)


@_jit
def bn_relu_head(z, gamma, beta, rm, rv, out, mu, var, inv, mode, eps, momentum, unbias, W3, head, col):
    """``out[:, :C] = relu(BN(z))`` (``out[:, C]`` is the constant 1 of the bias row), then the
    linear output layer into ``head[:, col:col + nu] = out @ W3`` (W3 (C + 1, nu), bias last).
    (Whole buffers and a column offset rather than strided views: numba vectorises contiguous
    arrays only.)"""
    _bn_forward_relu(z, gamma, beta, rm, rv, out, mu, var, inv, mode, eps, momentum, unbias)
    B = z.shape[0]
    C1, nu = W3.shape
    C = C1 - 1
    part = np.empty(_L, dtype=out.dtype)
    for i in range(B):
        for k in range(nu):
            head[i, col + k] = W3[C, k] + _dot(out[i, :C], W3[:C, k], part)


@_jit
def target_value(u, W3, r, gamma, y):
    """Eq. 19's target ``y = r + γ·Q'``, with ``Q' = relu(u) @ W3`` (u (B, C) the target critic's
    second-layer pre-activation, W3 (C + 1, 1) bias last, r (B, 1))."""
    B, C = u.shape
    g = np.empty(C, dtype=u.dtype)
    part = np.empty(_L, dtype=u.dtype)
    for i in range(B):
        for j in range(C):
            g[j] = max(u[i, j], _0)
        y[i] = r[i, 0] + gamma * (W3[C, 0] + _dot(g, W3[:C, 0], part))


@_jit
def critic_head_backward(u, W3, y, g2, G3, dg2, scale):
    """Critic output and loss backward: ``g2[:, :C] = relu(u)`` (``g2[:, C]`` = 1),
    ``Q = g2 @ W3``, ``dQ = scale·(Q − y)`` (scale = 2/B: ∂ mean((Q − y)²)/∂Q),
    ``G3 = g2ᵀ dQ`` (bias row included) and ``dg2 = (dQ W3ᵀ) ⊙ [u > 0]``."""
    B, C = u.shape
    dq = np.empty(B, dtype=u.dtype)
    part = np.empty(_L, dtype=u.dtype)
    for i in range(B):
        for j in range(C):
            g2[i, j] = max(u[i, j], _0)
        dq[i] = scale * ((W3[C, 0] + _dot(g2[i, :C], W3[:C, 0], part)) - y[i])
    for j in range(C + 1):
        G3[j, 0] = _0
    for i in range(B):
        for j in range(C + 1):
            G3[j, 0] += g2[i, j] * dq[i]
        for j in range(C):
            dg2[i, j] = dq[i] * W3[j, 0] if u[i, j] > 0 else _0


@_jit
def relu_bn_backward(dx, xout, z, mu, inv, gamma, dz, Ggamma, Gbeta):
    """Backward of ``xout = relu(BN(z))`` in ``"train"``/``"batch"`` mode: ``dx`` = ∂L/∂xout
    (B, C) → ``dz`` = ∂L/∂z, ``Ggamma``, ``Gbeta`` (batch statistics mu, inv of the forward):
    ``dz = γ·inv·(d − mean(d) − x̂·mean(d·x̂))`` with d = dx ⊙ [xout > 0], x̂ = (z − mu)·inv."""
    B, C = z.shape
    for c in range(C):
        Ggamma[c] = _0
        Gbeta[c] = _0
    for i in range(B):
        for c in range(C):
            d = dx[i, c] if xout[i, c] > 0 else _0
            dz[i, c] = d
            Gbeta[c] += d
            Ggamma[c] += d * ((z[i, c] - mu[c]) * inv[c])
    mb = np.empty(C, dtype=dz.dtype)
    mg = np.empty(C, dtype=dz.dtype)
    k = np.empty(C, dtype=dz.dtype)
    for c in range(C):
        mb[c] = Gbeta[c] / B
        mg[c] = Ggamma[c] / B
        k[c] = gamma[c] * inv[c]
    for i in range(B):
        for c in range(C):
            xhat = (z[i, c] - mu[c]) * inv[c]
            dz[i, c] = k[c] * (dz[i, c] - mb[c] - xhat * mg[c])


@_jit
def relu_bn_backward_lin(dx, xout, z, mu, inv, gamma, dz, Ggamma, Gbeta, s, GW):
    """``relu_bn_backward`` of a first layer, then its weight gradient ``GW = sᵀ dz``."""
    relu_bn_backward(dx, xout, z, mu, inv, gamma, dz, Ggamma, Gbeta)
    B, ns = s.shape
    C = z.shape[1]
    for k in range(ns):
        for c in range(C):
            GW[k, c] = _0
    for i in range(B):
        for k in range(ns):
            sk = s[i, k]
            for c in range(C):
                GW[k, c] += sk * dz[i, c]


@_jit
def actor_head_backward(u2, c3, c2, p, col, x2, a3, Ga3, dx2, c):
    """The actor's output gradient through the critic and eq. 21.

    ``u2`` (B, H) the critic's second-layer pre-activation at (s, p), ``c3`` (H + 1, 1) its output
    layer, ``c2`` its second layer whose rows ``col:col + nu`` take the action, ``p[:, col:col + nu]``
    the actor's output, ``x2`` (B, H + 1) the actor's last hidden layer (ones column last), ``a3``
    (H + 1, nu) its output layer.  ∇_p = ∂Q/∂p per sample; with c = −1/(2B) the surrogate's
    derivative ∂(−mean(∇'·p))/∂p with eq. 21's ∇' = (∇ − |∇|·p)/2 (bounds ±1) is
    ``dp = c∇ + |c∇|·p``.  Writes ``Ga3 = x2ᵀ dp`` (bias row included) and ``dx2 = dp a3[:H]ᵀ``
    (∂L/∂x2, before the ReLU)."""
    B, H = u2.shape
    nu = a3.shape[1]
    dp = np.empty((B, nu), dtype=u2.dtype)
    w = np.empty(H, dtype=u2.dtype)
    part = np.empty(_L, dtype=u2.dtype)
    for i in range(B):
        for j in range(H):
            w[j] = c3[j, 0] if u2[i, j] > 0 else _0
        for k in range(nu):
            cg = c * _dot(w, c2[col + k, :H], part)
            dp[i, k] = cg + abs(cg) * p[i, col + k]
    acc3 = np.zeros((nu, H + 1), dtype=u2.dtype)
    for i in range(B):
        for k in range(nu):
            dpk = dp[i, k]
            for j in range(H + 1):
                acc3[k, j] += x2[i, j] * dpk
    for j in range(H + 1):
        for k in range(nu):
            Ga3[j, k] = acc3[k, j]
    for i in range(B):
        for j in range(H):
            dx2[i, j] = dp[i, 0] * a3[j, 0]
        for k in range(1, nu):
            dpk = dp[i, k]
            for j in range(H):
                dx2[i, j] += dpk * a3[j, k]


@_jit
def adam_lerp(p, g, m, v, t, step_size, bc2_sqrt, beta1c, beta2, beta2c, eps, weight_decay, tau):
    """One Adam step as ``torch.optim.Adam`` (coupled L2: g + λθ; ``beta1c`` = 1 − β1,
    ``beta2c`` = 1 − β2, ``step_size`` = lr/(1 − β1ᵗ), ``bc2_sqrt`` = √(1 − β2ᵗ)) on flat arrays,
    then the soft update of the target ``t ← t + τ(p − t)`` (Alg. 1 lines 21–24) in the same pass."""
    for i in range(p.shape[0]):
        gi = g[i] + weight_decay * p[i]
        mi = m[i] + beta1c * (gi - m[i])
        vi = beta2 * v[i] + beta2c * gi * gi
        m[i] = mi
        v[i] = vi
        pi = p[i] - step_size * mi / (np.sqrt(vi) / bc2_sqrt + eps)
        p[i] = pi
        t[i] += tau * (pi - t[i])


@_jit
def lerp(t, p, tau):
    """Soft update ``t ← t + τ(p − t)`` (Alg. 1 lines 21–24)."""
    for i in range(p.shape[0]):
        t[i] += tau * (p[i] - t[i])
