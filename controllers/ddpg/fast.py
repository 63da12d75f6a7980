"""The same DDPG update as ``networks.ReferenceDDPG.update``, hand-written for speed.

Why: the autograd reference (fused Adam included) runs ≈ 210–300 updates/s on this CPU
(≈ 4 ms); almost all of that is per-operation overhead (module calls, the autograd graph,
PyTorch kernels made for large tensors costing 5–40 µs on these (32, 400) ones).  The work
itself is nine 32×400×300-sized matrix products (≈ 55–75 µs each here, near one core's fp32
peak) and Adam + the soft update streaming ≈ 9 MB of parameters, moments, gradients and
targets (≈ 2 × 80 µs).  This path does only that:

* every parameter, gradient, Adam moment and running statistic lives in one flat tensor;
  views give the layers (numpy for the products and the kernels, torch for the MKL and bf16
  opt-ins, same memory);
* the nine products are ``controllers.matmul.gemm`` (the same bits on every CPU; ``matmul="mkl"``:
  ``torch.mm``) into preallocated buffers; weights are stored
  transposed, ``(in, out)``, and every bias that batch norm does not replace is an extra row of
  its weight, multiplied by a constant column of ones in the activation buffers;
* everything between two products is one fused numba kernel (``kernels.py``): the first layers
  (2–5 inputs), batch norm in its modes and its backward, ReLU and its backward, the output
  heads, the loss gradient, eq. 21, and Adam with the target's soft update in the same pass;
* the backward pass is written out for the fixed architecture (the action enters the critic's
  second layer, so ∂Q/∂a needs only that layer); ``torch.set_flush_denormal(True)`` is set by
  the controller (denormal floats appear as training proceeds and made the products ≈ 8× slower).

Measured here (one thread, batch 32, siso sizes, minibatch sampling included; twelve 1-s
windows on a shared 2-core machine): the previous torch-ops version of this file median 641
updates/s (564–668), this one median 942 (742–989), the autograd reference median 279 (211–312);
``python -m bench perf``: median 858 (836–877).  Without sampling one update takes
≈ 0.90–1.1 ms, of which the nine products ≈ 0.57 ms and the two Adam + soft-update passes
≈ 0.16 ms (memory bound: ≈ 9 MB streamed); the kernels ≈ 0.15 ms.  Semantics (batch-norm modes, eq. 19–21, order of the updates) are those
documented in ``networks.py``; ``tests/test_ddpg.py`` checks gradients, parameters, running
statistics and targets after several updates against the autograd reference (float64: ≈ 1e−11
relative; float32: 1e−5 absolute).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..matmul import gemm, gemm_nt
from . import kernels as K
from .config import MATMULS, PRECISIONS
from .networks import Actor, Batch, Critic, init_networks

__all__ = ["FastDDPG", "PRECISIONS", "bf16_support", "warm_up_kernels"]



def bf16_support() -> str | None:
    """``None`` when this CPU multiplies bfloat16 matrices natively (AMX-BF16 or AVX512-BF16 as
    oneDNN reports them), else the reason it does not: without them PyTorch emulates bf16 and is
    slower than float32, so ``precision="bf16"`` is refused rather than silently slow."""
    try:
        if not torch.backends.mkldnn.is_available():
            return "PyTorch was built without oneDNN"
        if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
            return "this CPU has no bf16 matrix instructions (AVX512-BF16 / AMX-BF16)"
    except (AttributeError, RuntimeError) as e:   # an older or unusual build: no way to tell
        return f"PyTorch cannot tell whether this CPU supports bf16 ({e})"
    return None


def _layout(ns: int, nu: int, h1: int, h2: int) -> tuple[list[tuple[str, tuple[int, ...]]], int, int]:
    """The flat layout, in this order ('wt' = weight transposed, (in, out), with the bias as last row):

    * actor:  l1.wt (ns, h1) | bn1.weight, bn1.bias (h1) | l2.wt (h1, h2) | bn2.weight, bn2.bias (h2) | l3.wt (h2+1, nu)
    * critic: l1.wt (ns, h1) | bn1.weight, bn1.bias (h1) | l2.wt (h1+nu+1, h2) | l3.wt (h2+1, 1)
    * running statistics: actor bn1 mean, var | actor bn2 mean, var | critic bn1 mean, var

    Returns ``([(key, shape)], number of actor parameters, number of critic parameters)``."""
    actor = [("actor.l1.wt", (ns, h1)), ("actor.bn1.weight", (h1,)), ("actor.bn1.bias", (h1,)),
             ("actor.l2.wt", (h1, h2)), ("actor.bn2.weight", (h2,)), ("actor.bn2.bias", (h2,)),
             ("actor.l3.wt", (h2 + 1, nu))]
    critic = [("critic.l1.wt", (ns, h1)), ("critic.bn1.weight", (h1,)), ("critic.bn1.bias", (h1,)),
              ("critic.l2.wt", (h1 + nu + 1, h2)), ("critic.l3.wt", (h2 + 1, 1))]
    buffers = [("actor.bn1.running_mean", (h1,)), ("actor.bn1.running_var", (h1,)),
               ("actor.bn2.running_mean", (h2,)), ("actor.bn2.running_var", (h2,)),
               ("critic.bn1.running_mean", (h1,)), ("critic.bn1.running_var", (h1,))]
    n_actor = sum(math.prod(s) for _, s in actor)
    n_critic = sum(math.prod(s) for _, s in critic)
    return actor + critic + buffers, n_actor, n_critic


def _views(flat: torch.Tensor, layout: list[tuple[str, tuple[int, ...]]]) -> dict[str, torch.Tensor]:
    out, i = {}, 0
    for k, shape in layout:
        n = math.prod(shape)
        if i + n > flat.numel():
            break
        out[k] = flat[i:i + n].view(shape)
        i += n
    return out



class FastDDPG:
    """Actor, critic and targets in flat tensors with a hand-written update (see module doc)."""

    def __init__(self, ns: int, nu: int, cfg, generator: torch.Generator, dtype: torch.dtype = torch.float32) -> None:
        self.cfg, self.ns, self.nu, self.dtype = cfg, ns, nu, dtype
        self.precision = getattr(cfg, "precision", "fp32")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision={self.precision!r} is unknown; allowed: {list(PRECISIONS)}")
        if self.precision == "bf16":
            why = bf16_support()
            if why is not None:
                raise ValueError(f"precision='bf16' is not available here: {why}; use precision='fp32'")
            if dtype != torch.float32:
                raise ValueError(f"precision='bf16' keeps float32 master weights; dtype {dtype} is not allowed")
        #: bf16 shadows of the products' operands and results, and which source each holds now
        self._bf: dict[str, torch.Tensor] = {}
        self._bf_of: dict[tuple, torch.Tensor] = {}
        h1, h2 = (int(h) for h in cfg.hidden)
        self.h1, self.h2 = h1, h2
        self.layout, self.n_actor, self.n_critic = _layout(ns, nu, h1, h2)
        n_total = sum(math.prod(s) for _, s in self.layout)
        n_params = self.n_actor + self.n_critic
        self.theta = torch.zeros(n_total, dtype=dtype)         # online: params then running stats
        self.theta_t = torch.zeros(n_total, dtype=dtype)       # targets, same layout
        self.grad = torch.zeros(n_params, dtype=dtype)
        self.adam_m = torch.zeros(n_params, dtype=dtype)
        self.adam_v = torch.zeros(n_params, dtype=dtype)
        self.adam_step = {"actor": 0, "critic": 0}              # Adam's t per network
        self.P = _views(self.theta, self.layout)
        self.T = _views(self.theta_t, self.layout)
        self.G = _views(self.grad, self.layout)
        self._slices = {"actor": slice(0, self.n_actor), "critic": slice(self.n_actor, n_params),
                        "buffers": slice(n_params, n_total)}
        self._np_dtype = {torch.float32: np.float32, torch.float64: np.float64}.get(dtype)
        if self._np_dtype is None:
            raise ValueError(f"FastDDPG supports float32 and float64, got {dtype}")
        # numpy views of the same memory, for the kernels
        self.nP, self.nT, self.nG = ({k: v.numpy() for k, v in V.items()} for V in (self.P, self.T, self.G))
        self._flat = {"theta": self.theta.numpy(), "theta_t": self.theta_t.numpy(), "grad": self.grad.numpy(),
                      "m": self.adam_m.numpy(), "v": self.adam_v.numpy()}
        f = self._np_dtype
        self._c = dict(eps=f(cfg.bn_eps), momentum=f(cfg.bn_momentum), gamma=f(cfg.gamma), tau=f(cfg.tau),
                       beta1c=f(1 - cfg.adam_beta1), beta2=f(cfg.adam_beta2), beta2c=f(1 - cfg.adam_beta2),
                       adam_eps=f(cfg.adam_eps), wd_actor=f(cfg.actor_weight_decay),
                       wd_critic=f(cfg.critic_weight_decay))
        # transposed weight views for the backward products (made once; they follow the data)
        self._c2_top_t = self.nP["critic.l2.wt"][:h1].T
        self._a2_t = self.nP["actor.l2.wt"].T
        #: the products: the portable kernel (``controllers/matmul.py``: the same bits on every CPU),
        #: MKL (``matmul="mkl"``: ``torch.mm``, host-specific) or bf16 on oneDNN (host-specific)
        self.matmul = getattr(cfg, "matmul", "portable")
        if self.matmul not in MATMULS:
            raise ValueError(f"matmul={self.matmul!r} is unknown; allowed: {list(MATMULS)}")
        self._mm = (self._mm_bf16_np if self.precision == "bf16" else
                    self._mm_portable if self.matmul == "portable" else self._mm_mkl)
        self._scratch: dict[tuple, np.ndarray] = {}
        self._ws: _Workspace | None = None
        # initialise exactly as the reference does (same generator draws)
        kw = dict(hidden=(h1, h2), bn_momentum=cfg.bn_momentum, bn_eps=cfg.bn_eps)
        actor, critic = Actor(ns, nu, **kw), Critic(ns, nu, **kw)
        init_networks(actor, critic, generator, cfg.final_init)
        self.load_modules(actor, critic)
        self.theta_t.copy_(self.theta)
        self.updates = 0

    # --- conversion to/from the reference modules' state dicts ------------------------------
    @staticmethod
    def _net_views(views: dict[str, torch.Tensor], net: str):
        """``(key, layer, view)`` of network ``net``'s entries, ``key`` without the ``net.`` prefix."""
        prefix = net + "."
        for k, view in views.items():
            if k.startswith(prefix):
                key = k[len(prefix):]
                yield key, key.split(".")[0], view

    def _load(self, views: dict[str, torch.Tensor], net: str, sd: dict[str, torch.Tensor]) -> None:
        for key, layer, view in self._net_views(views, net):
            if key.endswith(".wt"):
                W = sd[f"{layer}.weight"]
                bias = sd.get(f"{layer}.bias")
                view[: W.shape[1]].copy_(W.t())
                if bias is not None:
                    view[W.shape[1]].copy_(bias)
            else:
                view.copy_(sd[key])

    def _dump(self, views: dict[str, torch.Tensor], net: str) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        for key, layer, view in self._net_views(views, net):
            if key.endswith(".wt"):
                has_bias = layer != "l1" and not (net == "actor" and layer == "l2")
                if has_bias:
                    out[f"{layer}.weight"] = view[:-1].t().clone()
                    out[f"{layer}.bias"] = view[-1].clone()
                else:
                    out[f"{layer}.weight"] = view.t().clone()
            else:
                out[key] = view.clone()
        return out

    def load_modules(self, actor: Actor, critic: Critic, actor_t: Actor | None = None,
                     critic_t: Critic | None = None) -> None:
        """Copy reference modules' parameters and running statistics in (targets optional)."""
        with torch.no_grad():
            for views, a, c in ((self.P, actor, critic), (self.T, actor_t, critic_t)):
                if a is not None and c is not None:
                    self._load(views, "actor", a.state_dict())
                    self._load(views, "critic", c.state_dict())

    def state_modules(self, target: bool = False) -> dict[str, dict[str, torch.Tensor]]:
        """``{"actor": state_dict, "critic": state_dict}`` (copies) in the reference modules' keys
        (without ``num_batches_tracked``)."""
        views = self.T if target else self.P
        return {"actor": self._dump(views, "actor"), "critic": self._dump(views, "critic")}

    def state_dict(self) -> dict[str, torch.Tensor | int]:
        return {"theta": self.theta.clone(), "theta_t": self.theta_t.clone(), "adam_m": self.adam_m.clone(),
                "adam_v": self.adam_v.clone(), "adam_step_actor": torch.tensor(float(self.adam_step["actor"])),
                "adam_step_critic": torch.tensor(float(self.adam_step["critic"])), "updates": self.updates}

    def load_state_dict(self, sd: dict) -> None:
        for k, dst in (("theta", self.theta), ("theta_t", self.theta_t), ("adam_m", self.adam_m),
                       ("adam_v", self.adam_v)):
            src = sd.get(k)
            if not isinstance(src, torch.Tensor) or src.shape != dst.shape:
                raise ValueError(f"checkpoint tensor {k!r} has shape {getattr(src, 'shape', None)}, "
                                 f"expected {tuple(dst.shape)} (different network or state sizes?)")
            dst.copy_(src)
        self.adam_step = {"actor": int(sd["adam_step_actor"]), "critic": int(sd["adam_step_critic"])}
        self.updates = int(sd["updates"])

    # --- acting -----------------------------------------------------------------------------
    def policy(self, s: torch.Tensor) -> torch.Tensor:
        """μ(s) in ``"eval"`` batch-norm mode, normalised action units, s (B, ns)."""
        with torch.no_grad():
            sn = s.to(self.dtype).numpy()
            B, h1, h2, f = sn.shape[0], self.h1, self.h2, self._np_dtype
            nP, c = self.nP, self._c
            z1, x1 = np.empty((B, h1), f), np.empty((B, h1), f)
            st1, st2 = (tuple(np.empty(h, f) for _ in range(3)) for h in (h1, h2))
            K.lin_bn_relu(sn, nP["actor.l1.wt"], nP["actor.bn1.weight"], nP["actor.bn1.bias"],
                          nP["actor.bn1.running_mean"], nP["actor.bn1.running_var"], z1, x1, *st1, K.EVAL,
                          c["eps"], c["momentum"], f(1))
            z2 = np.empty((B, h2), f)
            self._mm(x1, nP["actor.l2.wt"], z2)
            x2, out = np.ones((B, h2 + 1), f), np.empty((B, self.nu), f)
            K.bn_relu_head(z2, nP["actor.bn2.weight"], nP["actor.bn2.bias"], nP["actor.bn2.running_mean"],
                           nP["actor.bn2.running_var"], x2, *st2, K.EVAL, c["eps"], c["momentum"], f(1),
                           nP["actor.l3.wt"], out, 0)
            return torch.from_numpy(out)

    def actor_params(self) -> dict[str, torch.Tensor]:
        """The online actor in ``networks.fold_policy``'s layout: views of the flat parameters."""
        return {key: view for key, _, view in self._net_views(self.P, "actor")}

    # --- one update of Algorithm 1 (lines 13–24) -------------------------------------------------
    def update(self, b: Batch) -> None:
        r = b.r.reshape(-1, 1)
        for x in (b.s, b.a, r, b.s2):
            if x.dtype != self.dtype:
                raise ValueError(f"minibatch dtype {x.dtype} does not match the networks' {self.dtype}")
        with torch.no_grad():
            self._update(b.s.numpy(), b.a.numpy(), r.numpy(), b.s2.numpy())

    def _update(self, s: np.ndarray, a: np.ndarray, r: np.ndarray, s2: np.ndarray) -> None:
        """``s``, ``s2`` (B, ns), ``a`` (B, nu), ``r`` (B, 1) numpy views; see ``networks`` for the
        semantics.  ``self._mm`` for the nine products, ``kernels`` for the rest."""
        B = s.shape[0]
        ws = self._ws
        if ws is None or ws.B != B:
            ws = self._ws = _Workspace(B, self.h1, self.h2, self.nu, self.dtype)
        t, n, st = ws.t, ws.n, ws.stats
        h1, nu = self.h1, self.nu
        P, T, G, nP, nT, nG, c = self.P, self.T, self.G, self.nP, self.nT, self.nG, self._c
        eps, mom, unb = c["eps"], c["momentum"], ws.unbias
        mm = self._mm
        self._bf_of.clear()

        # 1. target y = r + γ Q'(s', μ'(s'))  (eq. 19), target networks in "eval" mode
        K.lin_bn_relu(s2, nT["actor.l1.wt"], nT["actor.bn1.weight"], nT["actor.bn1.bias"],
                      nT["actor.bn1.running_mean"], nT["actor.bn1.running_var"], n["z1_t"], n["x1_t"],
                      *st["actor1_t"], K.EVAL, eps, mom, unb)
        mm(n["x1_t"], nT["actor.l2.wt"], n["z2_t"])
        K.bn_relu_head(n["z2_t"], nT["actor.bn2.weight"], nT["actor.bn2.bias"], nT["actor.bn2.running_mean"],
                       nT["actor.bn2.running_var"], n["x2_t"], *st["actor2_t"], K.EVAL, eps, mom, unb,
                       nT["actor.l3.wt"], n["ga_t"], h1)                              # μ'(s') → critic input
        K.lin_bn_relu(s2, nT["critic.l1.wt"], nT["critic.bn1.weight"], nT["critic.bn1.bias"],
                      nT["critic.bn1.running_mean"], nT["critic.bn1.running_var"], n["zc_t"], n["ga_t"],
                      *st["critic1_t"], K.EVAL, eps, mom, unb)
        mm(n["ga_t"], nT["critic.l2.wt"], n["u_t"])
        K.target_value(n["u_t"], nT["critic.l3.wt"], r, c["gamma"], n["y"])

        # 2. critic: Adam on mean((Q(s, a) − y)²) + L2, "train" mode (eq. 19, Alg. 1 line 16)
        mu, var, inv = st["critic1"]
        K.lin_bn_relu(s, nP["critic.l1.wt"], nP["critic.bn1.weight"], nP["critic.bn1.bias"],
                      nP["critic.bn1.running_mean"], nP["critic.bn1.running_var"], n["zc"], n["ga"],
                      mu, var, inv, K.TRAIN, eps, mom, unb)
        n["ga"][:, h1:h1 + nu] = a
        mm(n["ga"], nP["critic.l2.wt"], n["u"])
        K.critic_head_backward(n["u"], nP["critic.l3.wt"], n["y"], n["g2"], nG["critic.l3.wt"], n["dg2"],
                               ws.loss_scale)                                          # ∂ mean((Q − y)²)/∂Q
        mm(ws.ga_T, n["dg2"], nG["critic.l2.wt"])                               # incl. bias row
        mm(n["dg2"], self._c2_top_t, n["dg1"])
        K.relu_bn_backward_lin(n["dg1"], n["ga"], n["zc"], mu, inv, nP["critic.bn1.weight"], n["dzc"],
                               nG["critic.bn1.weight"], nG["critic.bn1.bias"], s, nG["critic.l1.wt"])
        self._adam("critic", self.cfg.critic_lr, c["wd_critic"])                      # + its target (step 4)

        # 3. actor: p = μ(s) ("train"); ∇_p = ∂Q(s, p)/∂p with the updated critic ("batch");
        #    eq. 21; ascent on Q (eq. 20, Alg. 1 lines 17–19)
        mu1, _, inv1 = st["actor1"]
        mu2, _, inv2 = st["actor2"]
        K.lin_bn_relu(s, nP["actor.l1.wt"], nP["actor.bn1.weight"], nP["actor.bn1.bias"],
                      nP["actor.bn1.running_mean"], nP["actor.bn1.running_var"], n["z1"], n["x1"],
                      *st["actor1"], K.TRAIN, eps, mom, unb)
        mm(n["x1"], nP["actor.l2.wt"], n["z2"])
        K.bn_relu_head(n["z2"], nP["actor.bn2.weight"], nP["actor.bn2.bias"], nP["actor.bn2.running_mean"],
                       nP["actor.bn2.running_var"], n["x2"], *st["actor2"], K.TRAIN, eps, mom, unb,
                       nP["actor.l3.wt"], n["gp"], h1)                                # p → the critic's input
        K.lin_bn_relu(s, nP["critic.l1.wt"], nP["critic.bn1.weight"], nP["critic.bn1.bias"],
                      nP["critic.bn1.running_mean"], nP["critic.bn1.running_var"], n["zcb"], n["gp"],
                      *st["critic1_b"], K.BATCH, eps, mom, unb)
        mm(n["gp"], nP["critic.l2.wt"], n["u2"])
        K.actor_head_backward(n["u2"], nP["critic.l3.wt"], nP["critic.l2.wt"], n["gp"], h1, n["x2"],
                              nP["actor.l3.wt"], nG["actor.l3.wt"], n["dx2"], ws.actor_scale)  # eq. 21
        K.relu_bn_backward(n["dx2"], n["x2"], n["z2"], mu2, inv2, nP["actor.bn2.weight"], n["dz2"],
                           nG["actor.bn2.weight"], nG["actor.bn2.bias"])
        mm(ws.x1_T, n["dz2"], nG["actor.l2.wt"])
        mm(n["dz2"], self._a2_t, n["dx1"])
        K.relu_bn_backward_lin(n["dx1"], n["x1"], n["z1"], mu1, inv1, nP["actor.bn1.weight"], n["dz1"],
                               nG["actor.bn1.weight"], nG["actor.bn1.bias"], s, nG["actor.l1.wt"])
        self._adam("actor", self.cfg.actor_lr, c["wd_actor"])                         # + its target (step 4)

        # 4. targets θ' ← τθ + (1 − τ)θ' (Alg. 1 lines 21–24): the weights were soft-updated in
        #    the Adam kernels right after each step (data still in cache); here the running statistics
        sl = self._slices["buffers"]
        K.lerp(self._flat["theta_t"][sl], self._flat["theta"][sl], c["tau"])
        self.updates += 1

    def _adam(self, net: str, lr: float, weight_decay) -> None:
        """Adam (as ``torch.optim.Adam``, coupled L2) on one network's flat slice, then its target."""
        sl, cfg, c, fl, f = self._slices[net], self.cfg, self._c, self._flat, self._np_dtype
        self.adam_step[net] += 1
        self._bf_of.clear()          # the weights change: their bf16 shadows are stale
        t = self.adam_step[net]
        K.adam_lerp(fl["theta"][sl], fl["grad"][sl], fl["m"][sl], fl["v"][sl], fl["theta_t"][sl],
                    f(lr / (1 - cfg.adam_beta1 ** t)), f(math.sqrt(1 - cfg.adam_beta2 ** t)), c["beta1c"],
                    c["beta2"], c["beta2c"], c["adam_eps"], weight_decay, c["tau"])


    # --- the products ------------------------------------------------------------------------------
    def _mm_portable(self, a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
        """``out = a @ b`` on numpy views with the portable kernel; ``b`` a weight or its transpose."""
        if b.shape[1] > 1 and b.strides[1] != b.itemsize:        # a transposed weight: (W @ aᵀ)ᵀ
            gemm_nt(a, b.T, out, self._scratch_of("at", a.shape[::-1]), self._scratch_of("ct", out.shape[::-1]))
        else:
            gemm(a, b, out)

    def _scratch_of(self, role: str, shape: tuple[int, ...]) -> np.ndarray:
        key = (role,) + tuple(shape)
        buf = self._scratch.get(key)
        if buf is None:
            buf = self._scratch[key] = np.empty(shape, self._np_dtype)
        return buf

    @staticmethod
    def _mm_mkl(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
        torch.mm(torch.from_numpy(a), torch.from_numpy(b), out=torch.from_numpy(out))

    def _mm_bf16_np(self, a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
        self._mm_bf16(torch.from_numpy(a), torch.from_numpy(b), torch.from_numpy(out))

    def _mm_bf16(self, a: torch.Tensor, b: torch.Tensor, out: torch.Tensor) -> None:
        """``out = a @ b`` with both operands rounded to bfloat16 and the product (accumulated in
        float32 by oneDNN, rounded to bf16) copied into the float32 ``out``."""
        ob = self._shadow(("out",) + tuple(out.shape), out.shape)
        torch.mm(self._to_bf16(a), self._to_bf16(b), out=ob)
        out.copy_(ob)

    def _to_bf16(self, x: torch.Tensor) -> torch.Tensor:
        """A bf16 copy of ``x`` in a preallocated buffer.  A transposed view is converted as the
        contiguous tensor it views (then transposed back), so a source used by a forward and a
        backward product is converted once per weight change (``_bf_of`` is cleared then)."""
        if not x.is_contiguous() and x.t().is_contiguous():
            return self._to_bf16(x.t()).t()
        key = (x.data_ptr(), tuple(x.shape), tuple(x.stride()))
        buf = self._bf_of.get(key)
        if buf is None:      # the leading rows of a tensor already converted (the critic's l2 without its action rows)
            for (ptr, shape, stride), whole in self._bf_of.items():
                if ptr == key[0] and stride == key[2] and shape[1:] == key[1][1:] and shape[0] >= key[1][0]:
                    return whole[:key[1][0]]
            buf = self._shadow(("in",) + key, x.shape)
            buf.copy_(x)
            self._bf_of[key] = buf
        return buf

    def _shadow(self, key: tuple, shape) -> torch.Tensor:
        buf = self._bf.get(key)
        if buf is None:
            with torch.inference_mode(False):
                buf = self._bf[key] = torch.empty(tuple(shape), dtype=torch.bfloat16)
        return buf


class _Workspace:
    """Activation buffers and saved batch statistics for one batch size ``B``: torch tensors
    (``t``, for the products) and numpy views of the same memory (``n``, for the kernels).
    Buffers that feed a layer with a bias row end in a constant column of ones."""

    def __init__(self, B: int, h1: int, h2: int, nu: int, dtype: torch.dtype) -> None:
        shapes = {  # target pass | critic pass | actor pass
            "z1_t": (B, h1), "x1_t": (B, h1), "z2_t": (B, h2), "x2_t": (B, h2 + 1), "zc_t": (B, h1),
            "ga_t": (B, h1 + nu + 1), "u_t": (B, h2), "y": (B,),
            "zc": (B, h1), "ga": (B, h1 + nu + 1), "u": (B, h2), "g2": (B, h2 + 1), "dg2": (B, h2),
            "dg1": (B, h1), "dzc": (B, h1),
            "z1": (B, h1), "x1": (B, h1), "z2": (B, h2), "x2": (B, h2 + 1), "zcb": (B, h1), "gp": (B, h1 + nu + 1),
            "u2": (B, h2), "dx2": (B, h2), "dz2": (B, h2), "dx1": (B, h1), "dz1": (B, h1)}
        with torch.inference_mode(False):  # ordinary tensors, usable with or without inference mode
            self.t = {k: torch.ones(shape, dtype=dtype) for k, shape in shapes.items()}
        self.n = {k: v.numpy() for k, v in self.t.items()}
        self.ga_T, self.x1_T = self.n["ga"].T, self.n["x1"].T   # for the weight gradients
        f = self.n["y"].dtype.type
        #: (mean, variance, 1/σ) of each batch norm use
        self.stats = {k: tuple(np.zeros(h, f) for _ in range(3)) for k, h in (
            ("actor1_t", h1), ("actor2_t", h2), ("critic1_t", h1), ("critic1", h1), ("actor1", h1), ("actor2", h2),
            ("critic1_b", h1))}
        self.B = B
        self.unbias = f(B / (B - 1) if B > 1 else 1.0)   # running variance is the unbiased one
        self.loss_scale = f(2.0 / B)                       # ∂ mean((Q − y)²)/∂Q = 2(Q − y)/B
        self.actor_scale = f(-0.5 / B)                     # c of eq. 21's surrogate (kernels.actor_head_backward)


def warm_up_kernels() -> float:
    """Compile every kernel specialisation that training and acting use — or load it from numba's
    on-disk cache — in this process; returns the seconds it took.  ``bench`` calls it once before
    starting its worker processes, so they load the cache instead of compiling it concurrently
    (numba's cache is not guarded against simultaneous writers)."""
    import time

    from .config import DDPGConfig
    from .replay import ReplayMemory
    t0 = time.perf_counter()
    cfg = DDPGConfig("quick", hidden=(8, 6))                    # the sizes do not change the compiled code
    gen = torch.Generator().manual_seed(0)
    learner = FastDDPG(2, 1, cfg, gen)
    replay = ReplayMemory(64, 2, 1, gen)
    replay.data.uniform_(-1, 1, generator=gen)
    replay.size = 64
    learner.update(replay.sample(cfg.batch_size))              # minibatches are strided views, as in training
    learner.policy(torch.zeros(1, 2))
    return time.perf_counter() - t0
