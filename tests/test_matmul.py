"""The portable matrix products (controllers/matmul.py): every code path gives the bits of the
one-chain-per-element definition, for any shape, layout and instruction set."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers.matmul import gemm, gemm_nt, matmul, reference_gemm

ROOT = Path(__file__).resolve().parents[1]
#: edges of every tile (6 × 16 main tile; 8, 4, 1 columns; 2, 1 rows) and the DDPG update's shapes
SHAPES = [(1, 1, 1), (7, 5, 3), (13, 17, 29), (6, 3, 16), (2, 9, 8), (5, 4, 4), (32, 402, 300), (402, 32, 300),
          (1, 400, 300), (400, 300, 32), (256, 403, 300), (3, 0, 5)]


def _operands(M, K, N, dtype, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((M, K)).astype(dtype), rng.standard_normal((K, N)).astype(dtype)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("shape", SHAPES)
def test_gemm_is_the_element_chain_bit_for_bit(shape, dtype):
    A, B = _operands(*shape, dtype)
    ref = np.full((shape[0], shape[2]), np.nan, dtype)
    reference_gemm(A, B, ref)
    for a in (A, np.asfortranarray(A)):                   # the layout of A does not matter
        out = np.full_like(ref, np.nan)
        gemm(a, B, out)
        assert np.array_equal(out, ref)
    exact = A.astype(np.float64) @ B.astype(np.float64)
    scale = np.abs(A).astype(np.float64) @ np.abs(B).astype(np.float64) + 1e-300
    assert np.max(np.abs(ref - exact) / scale) < (1e-5 if dtype == np.float32 else 1e-13)


def test_products_with_a_transposed_weight_have_the_same_chains():
    A, W = _operands(32, 300, 400, np.float32, seed=3)
    W = np.ascontiguousarray(W.T)                           # (400, 300), the weight as stored
    out, ref = np.empty((32, 400), np.float32), np.empty((32, 400), np.float32)
    gemm_nt(A, W, out, np.empty((300, 32), np.float32), np.empty((400, 32), np.float32))
    reference_gemm(A, np.ascontiguousarray(W.T), ref)
    assert np.array_equal(out, ref)
    assert np.array_equal(matmul(A, W.T), ref)              # matmul copies a strided B


def test_bad_operands_are_one_line_errors():
    A, B = _operands(4, 3, 5, np.float32)
    with pytest.raises(ValueError, match="shapes do not match"):
        gemm(A, B, np.empty((4, 6), np.float32))
    with pytest.raises(ValueError, match="unit column stride"):
        gemm(A, np.asfortranarray(B), np.empty((4, 5), np.float32))
    with pytest.raises(ValueError, match="float32/float64"):
        matmul(A, B.astype(np.float64))


_PROBE = """
import hashlib, numpy as np, torch
from controllers.matmul import gemm
from controllers.ddpg.config import DDPGConfig
from controllers.ddpg.fast import FastDDPG
from controllers.ddpg.networks import Batch
h = hashlib.sha256()
rng = np.random.default_rng(1)
for M, K, N in [(32, 402, 300), (402, 32, 300), (13, 17, 29)]:
    A = rng.standard_normal((M, K)).astype(np.float32); B = rng.standard_normal((K, N)).astype(np.float32)
    C = np.empty((M, N), np.float32); gemm(A, B, C); h.update(C.tobytes())
cfg = DDPGConfig("paper", hidden=(40, 30), batch_size=16)
f = FastDDPG(3, 2, cfg, torch.Generator().manual_seed(0))
g = torch.Generator().manual_seed(1)
for _ in range(5):
    s, a, r, s2 = (torch.rand(16, n, generator=g) * 2 - 1 for n in (3, 2, 1, 3))
    f.update(Batch(s, a, r[:, 0], s2))
h.update(f.theta.numpy().tobytes()); h.update(f.policy(torch.zeros(2, 3)).numpy().tobytes())
print(h.hexdigest())
"""


def _probe(tmp_path: Path, tag: str, **env: str) -> str:
    e = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CPU")}
    e.update(env, NUMBA_CACHE_DIR=str(tmp_path / tag), PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-c", _PROBE], env=e, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout.strip().splitlines()[-1]


def test_the_bits_do_not_depend_on_the_instruction_set(tmp_path):
    """Products and a few DDPG updates compiled for this CPU and for numba's ``generic`` x86-64
    target (SSE2, no FMA unit: ``llvm.fma`` becomes libm's correctly rounded ``fma``) agree bit
    for bit — the evidence, within one machine, that the vector width and instruction set do not
    reach the results (across CPU models: the committed baseline, ``bench check``)."""
    host = _probe(tmp_path, "host")
    assert _probe(tmp_path, "generic", NUMBA_CPU_NAME="generic") == host
    assert hashlib.sha256().hexdigest() != host
