"""The SB3 rows' portable products (controllers/sb3/portable.py, the act path of policy.py): the
layer equals nn.Linear to float rounding and the one-chain-per-element definition bit for bit,
build_model uses it by default, and a short training gives the same parameters when numba
compiles for its generic x86-64 target as for this CPU."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import plants
from controllers.matmul import reference_gemm
from controllers.sb3.config import SB3Config
from controllers.sb3.portable import PortableLinear, portable
from controllers.sb3.train import build_model, make_train_env

ROOT = Path(__file__).resolve().parents[1]


def _reference(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    C = np.empty((A.shape[0], B.shape[1]), A.dtype)
    reference_gemm(np.ascontiguousarray(A), np.ascontiguousarray(B), C)
    return C


def _pair(K: int, N: int, dtype=torch.float32, seed=0):
    torch.manual_seed(seed)
    lin = torch.nn.Linear(K, N, dtype=dtype)
    port = torch.nn.Linear(K, N, dtype=dtype)
    port.load_state_dict(lin.state_dict())
    assert portable(port) == 1 and type(port) is PortableLinear
    return lin, port


@pytest.mark.parametrize("M, K, N", [(256, 3, 400), (37, 400, 300), (256, 300, 1), (1, 400, 300), (5, 7, 2)])
def test_forward_and_gradients_match_nn_linear_and_the_definition(M, K, N):
    lin, port = _pair(K, N)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(M, K, generator=g)
    gy = torch.randn(M, N, generator=g)
    W, b = port.weight.detach().numpy(), port.bias.detach().numpy()
    outs = {}
    for name, m in (("mkl", lin), ("portable", port)):
        xr = x.clone().requires_grad_(True)
        y = m(xr)
        y.backward(gy)
        outs[name] = (y.detach().numpy(), xr.grad.numpy(), m.weight.grad.numpy(), m.bias.grad.numpy())
    for a, p in zip(outs["mkl"], outs["portable"]):
        assert a.shape == p.shape and np.max(np.abs(a - p)) <= 1e-5 * max(1.0, float(np.max(np.abs(a))))
    y, gx, gW, gb = outs["portable"]
    xn, gyn = x.numpy(), gy.numpy()
    assert np.array_equal(y, _reference(xn, W.T) + b)                       # the product, then the bias
    assert np.array_equal(gx, _reference(gyn, W))
    assert np.array_equal(gW, _reference(gyn.T, xn))
    assert np.array_equal(gb, _reference(np.ones((1, M), np.float32), gyn)[0])
    with torch.no_grad():                                                    # the path without autograd
        assert np.array_equal(port(x).numpy(), y)


def test_weight_changes_are_seen_and_other_shapes_work():
    lin, port = _pair(6, 4, dtype=torch.float64)
    x = torch.randn(3, 2, 6, dtype=torch.float64)
    for step in range(3):
        y = port(x)                                                          # grad mode: the cached Wᵀ
        assert y.shape == (3, 2, 4) and torch.allclose(y, lin(x), atol=1e-12, rtol=0)
        with torch.no_grad():
            assert torch.allclose(port(x[0, 0]), lin(x[0, 0]), atol=1e-12, rtol=0)   # 1-D, one row
            for m in (lin, port):
                m.weight.add_(0.5)                                           # an optimizer step (in place)
                m.weight.data.mul_(0.9)                                      # a Polyak update (.data, uncounted)
            assert torch.allclose(port(x), lin(x), atol=1e-12, rtol=0)
    with pytest.raises(TypeError, match="float64 weights need a float64 input"):
        port(x.float())


def test_build_model_uses_the_portable_layers_unless_mkl_is_asked_for():
    case = plants.make_case("siso")
    for algo in ("TD3", "SAC"):
        cfg = SB3Config(algo=algo, net_arch=(8,))
        types = {type(m) for m in build_model(cfg, make_train_env(case, cfg)).policy.modules()}
        assert PortableLinear in types and torch.nn.Linear not in types
    cfg = SB3Config(algo="TD3", net_arch=(8,), matmul="mkl")
    assert PortableLinear not in {type(m) for m in build_model(cfg, make_train_env(case, cfg)).policy.modules()}
    env = {"reward": "linear"}
    assert SB3Config(matmul="mkl").training_key("siso", 300, env) != SB3Config().training_key("siso", 300, env)
    with pytest.raises(ValueError, match="matmul"):
        SB3Config(matmul="blas")
    from controllers.registry import REGISTRY
    assert all(REGISTRY[n].cpu_independent for n in ("td3", "sac", "sb3_ddpg"))


def test_numpy_policy_is_the_element_chains_and_libm_tanh():
    from controllers.sb3.policy import NumpyPolicy
    rng = np.random.default_rng(2)
    W1, b1, W2, b2 = rng.standard_normal((30, 3)), rng.standard_normal(30), rng.standard_normal((2, 30)), rng.standard_normal(2)
    pol = NumpyPolicy([(W1, b1), "Tanh", (W2, b2), "Tanh"], np.array([-1.0, 0.0]), np.array([1.0, 4.0]), squash=True)
    obs = rng.standard_normal(3).astype(np.float32)
    h = obs.astype(np.float64)[None, :]
    for W, b in ((W1, b1), (W2, b2)):
        h = _reference(h, W.T) + b
        h = np.array([[math.tanh(v) for v in h[0]]])
    assert np.array_equal(pol(obs), pol.low + 0.5 * (h[0] + 1.0) * (pol.high - pol.low))


_PROBE = """
import hashlib, numpy as np, torch
torch.set_num_threads(1)
import plants
from controllers.sb3.config import SB3Config
from controllers.sb3.policy import from_model
from controllers.sb3.train import build_model, make_train_env
h = hashlib.sha256()
for algo in ("TD3", "SAC"):
    cfg = SB3Config(algo=algo, seed=0, net_arch=(24, 16))
    model = build_model(cfg, make_train_env(plants.make_case("siso"), cfg))
    model.learn(260)
    h.update(torch.nn.utils.parameters_to_vector(model.policy.parameters()).detach().numpy().tobytes())
    pol = from_model(model)
    h.update(np.array([pol(np.array([x, 6.0], np.float32)) for x in np.linspace(0, 10, 7)]).tobytes())
print(h.hexdigest())
"""


def test_training_does_not_depend_on_the_instruction_set(tmp_path):
    """A short TD3 and SAC training (160 updates each) and the act path, with the products compiled
    for this CPU and for numba's ``generic`` x86-64 target (SSE2, no FMA unit), each in a fresh
    numba cache: the same bits.  (ATen's own kernels are this CPU's in both; paper/decisions.md.)"""
    hashes = []
    for target in ("host", "generic"):
        env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_CPU")}
        env.update({"NUMBA_CACHE_DIR": str(tmp_path / target), "PYTHONPATH": str(ROOT)},
                   **({"NUMBA_CPU_NAME": "generic"} if target == "generic" else {}))
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=600,
                             cwd=ROOT)
        assert res.returncode == 0, res.stderr[-2000:]
        hashes.append(res.stdout.strip().splitlines()[-1])
    assert hashes[0] == hashes[1] and len(hashes[0]) == 64
