"""The same DDPG update as ``networks.ReferenceDDPG.update``, hand-written for speed.

Why: the autograd reference (fused Adam included) runs ≈ 230–270 updates/s on this CPU
(≈ 4 ms).  The update needs nine 32×400×300-sized matrix products, ≈ 60 µs each here (≈ 77 % of
one core's AVX-512 fp32 peak), and Adam + the soft update stream ≈ 5 MB of parameters, moments
and targets (≈ 0.27 ms, memory bound) — a floor of ≈ 0.8–0.9 ms; the rest of the reference's
time is per-operation overhead (module calls, the autograd graph, ≈ 5–10 µs per small op).
So this path issues as few operations as it can:

* every parameter, gradient, Adam moment and running statistic lives in one flat tensor;
  views give the layers; Adam is one fused kernel per network, and each network's target is
  soft-updated by one ``lerp_`` right after its Adam step (data still in cache);
* weights are stored transposed, ``(in, out)``, so forward products are ``x @ W`` without a
  transposed operand (≈ 20 % faster here), and every bias that batch norm does not replace is
  stored as an extra row of its weight, multiplied by a constant column of ones kept in the
  preallocated activation buffers — forward ``addmm`` and the bias-gradient sums disappear;
* the backward pass is written out for the fixed architecture (the action enters the critic's
  second layer, so ∂Q/∂a needs only that layer), batch norm uses the fused ATen kernels (the
  ones autograd calls), ReLU's backward is ``threshold_backward``; eq. 21 takes two ops;
* no autograd (``torch.no_grad``), and ``torch.set_flush_denormal(True)`` (denormal floats
  appear as training proceeds and made the products ≈ 8× slower).

About 55 operations per update, 9 of them large products: ≈ 510–620 updates/s here against
≈ 230–300 for the reference (1.7–2.5×, depending on the machine's load) — short of the 800/s
target: the products and the memory-bound Adam/soft update alone cap it near 1100–1250/s.
Semantics (batch-norm modes, eq. 19–21, order of the updates) are those documented in
``networks.py``; ``tests/test_ddpg.py`` checks gradients, parameters, running statistics and
targets after several updates against the autograd reference to 1e−5.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .networks import Actor, Batch, Critic, init_networks

__all__ = ["FastDDPG", "adam_step_", "LAYOUT_DOC"]

_relu_backward = torch.ops.aten.threshold_backward        # grad where out > 0 else 0 (ReLU backward)
_native_bn = torch.native_batch_norm                      # (out, saved mean, saved 1/σ); training=True
#                                                           updates running stats (unbiased var) in place
_native_bn_backward_out = torch.ops.aten.native_batch_norm_backward.out

LAYOUT_DOC = """flat layout (in this order); 'wt' = weight transposed, (in, out), with the bias as last row
  actor:  l1.wt (ns, h1) | bn1.weight, bn1.bias (h1) | l2.wt (h1, h2) | bn2.weight, bn2.bias (h2) | l3.wt (h2+1, nu)
  critic: l1.wt (ns, h1) | bn1.weight, bn1.bias (h1) | l2.wt (h1+nu+1, h2) | l3.wt (h2+1, 1)
  running statistics: actor bn1 mean, var | actor bn2 mean, var | critic bn1 mean, var"""


def _layout(ns: int, nu: int, h1: int, h2: int) -> tuple[list[tuple[str, tuple[int, ...]]], int, int]:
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


def adam_step_(p: torch.Tensor, g: torch.Tensor, m: torch.Tensor, v: torch.Tensor, step: torch.Tensor, *,
               lr: float, beta1: float, beta2: float, eps: float, weight_decay: float) -> None:
    """One Adam step (Kingma & Ba, as ``torch.optim.Adam``: coupled L2 ``g + λθ``) on flat tensors."""
    step += 1
    if hasattr(torch, "_fused_adam_"):
        torch._fused_adam_([p], [g], [m], [v], [], [step], lr=lr, beta1=beta1, beta2=beta2,
                           weight_decay=weight_decay, eps=eps, amsgrad=False, maximize=False)
        return
    t = float(step)  # pragma: no cover - fallback for torch builds without the fused kernel
    if weight_decay:
        g = g.add(p, alpha=weight_decay)
    m.mul_(beta1).add_(g, alpha=1 - beta1)
    v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
    denom = (v.sqrt() / math.sqrt(1 - beta2 ** t)).add_(eps)
    p.addcdiv_(m, denom, value=-lr / (1 - beta1 ** t))


class FastDDPG:
    """Actor, critic and targets in flat tensors with a hand-written update (see module doc)."""

    #: soft-update each network's target right after its Adam step (same result, data still in cache)
    split_soft_update = True

    def __init__(self, ns: int, nu: int, cfg, generator: torch.Generator, dtype: torch.dtype = torch.float32) -> None:
        self.cfg, self.ns, self.nu, self.dtype = cfg, ns, nu, dtype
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
        self.adam_step = {"actor": torch.zeros((), dtype=dtype), "critic": torch.zeros((), dtype=dtype)}
        self.P = _views(self.theta, self.layout)
        self.T = _views(self.theta_t, self.layout)
        self.G = _views(self.grad, self.layout)
        self._slices = {"actor": slice(0, self.n_actor), "critic": slice(self.n_actor, n_params),
                        "buffers": slice(n_params, n_total)}
        self._buf_B = -1
        # initialise exactly as the reference does (same generator draws)
        kw = dict(hidden=(h1, h2), bn_momentum=cfg.bn_momentum, bn_eps=cfg.bn_eps)
        actor, critic = Actor(ns, nu, **kw), Critic(ns, nu, **kw)
        init_networks(actor, critic, generator, cfg.final_init)
        self.load_modules(actor, critic)
        self.theta_t.copy_(self.theta)
        self.updates = 0

    # --- conversion to/from the reference modules' state dicts ------------------------------
    def _load(self, views: dict[str, torch.Tensor], net: str, sd: dict[str, torch.Tensor]) -> None:
        for k, view in views.items():
            n, key = k.split(".", 1)
            if n != net:
                continue
            layer = key.split(".")[0]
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
        for k, view in views.items():
            n, key = k.split(".", 1)
            if n != net:
                continue
            layer = key.split(".")[0]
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
                "adam_v": self.adam_v.clone(), "adam_step_actor": self.adam_step["actor"].clone(),
                "adam_step_critic": self.adam_step["critic"].clone(), "updates": self.updates}

    def load_state_dict(self, sd: dict) -> None:
        for k, dst in (("theta", self.theta), ("theta_t", self.theta_t), ("adam_m", self.adam_m),
                       ("adam_v", self.adam_v)):
            src = sd.get(k)
            if not isinstance(src, torch.Tensor) or src.shape != dst.shape:
                raise ValueError(f"checkpoint tensor {k!r} has shape {getattr(src, 'shape', None)}, "
                                 f"expected {tuple(dst.shape)} (different network or state sizes?)")
            dst.copy_(src)
        self.adam_step["actor"].copy_(sd["adam_step_actor"])
        self.adam_step["critic"].copy_(sd["adam_step_critic"])
        self.updates = int(sd["updates"])

    # --- acting -----------------------------------------------------------------------------
    def policy(self, s: torch.Tensor) -> torch.Tensor:
        """μ(s) in ``"eval"`` batch-norm mode, normalised action units, s (B, ns)."""
        with torch.no_grad():
            P = self.P
            h = self._bn(s @ P["actor.l1.wt"], P, "actor.bn1", "eval")[0].relu_()
            h = self._bn(h @ P["actor.l2.wt"], P, "actor.bn2", "eval")[0].relu_()
            W3 = P["actor.l3.wt"]
            return torch.addmm(W3[-1], h, W3[:-1])

    def folded_actor(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The online actor in eval mode with batch norm folded into the linear layers:
        ``[(W, b)]`` (numpy float64, ``W`` as (out, in)), see ``networks.fold_actor``."""
        from .networks import fold_actor
        st = self.state_modules()["actor"]
        return [(W.double().numpy(), b.double().numpy()) for W, b in fold_actor(st, self.cfg.bn_eps)]

    def fold_numpy(self, scaling) -> list[tuple[np.ndarray, np.ndarray]]:
        """The online actor in eval mode, batch norm, input normalisation and action scaling
        folded in: ``[(W, b)] × 3`` with ``W`` as (in, out), float32 numpy, physical units
        (``u = W3ᵀ relu(W2ᵀ relu(W1ᵀ x + b1) + b2) + b3``); same maths as ``networks.fold_actor``."""
        with torch.no_grad():
            P, eps, h2 = self.P, self.cfg.bn_eps, self.h2
            f = torch.float32
            sc, sh = torch.as_tensor(scaling.s_centre, dtype=f), torch.as_tensor(scaling.s_half, dtype=f)
            um, uh = torch.as_tensor(scaling.u_mid, dtype=f), torch.as_tensor(scaling.u_half, dtype=f)
            out = []
            W = P["actor.l1.wt"].to(f) / sh[:, None]                    # s = (x − c)/h
            for i, Wt in ((1, W), (2, P["actor.l2.wt"].to(f))):
                k = P[f"actor.bn{i}.weight"].to(f) * (P[f"actor.bn{i}.running_var"].to(f) + eps).rsqrt()
                b = P[f"actor.bn{i}.bias"].to(f) - P[f"actor.bn{i}.running_mean"].to(f) * k
                Wk = Wt * k
                if i == 1:
                    b = b - sc @ Wk
                out.append((Wk.numpy(), b.numpy()))
            W3 = P["actor.l3.wt"].to(f)
            out.append(((W3[:h2] * uh).numpy(), (um + uh * W3[h2]).numpy()))
            return out

    # --- building blocks ----------------------------------------------------------------------
    def _bn(self, x: torch.Tensor, V: dict[str, torch.Tensor], pre: str, mode: str):
        """Batch norm in ``networks.batch_norm``'s modes with the fused kernel; returns
        (out, saved mean, saved 1/σ).  ``"train"`` updates the running statistics in place."""
        w, b, eps = V[f"{pre}.weight"], V[f"{pre}.bias"], self.cfg.bn_eps
        if mode == "eval":
            return _native_bn(x, w, b, V[f"{pre}.running_mean"], V[f"{pre}.running_var"], False, 0.0, eps)
        if mode == "train":
            return _native_bn(x, w, b, V[f"{pre}.running_mean"], V[f"{pre}.running_var"], True,
                              self.cfg.bn_momentum, eps)
        return _native_bn(x, w, b, None, None, True, 0.0, eps)

    def _bn_backward(self, dout: torch.Tensor, x: torch.Tensor, pre: str, saved, dx: torch.Tensor) -> torch.Tensor:
        """Backward of a ``"train"``-mode batch norm: dγ, dβ straight into the gradient; dx into ``dx``."""
        _native_bn_backward_out(dout, x, self.P[f"{pre}.weight"], None, None, saved[1], saved[2], True,
                                self.cfg.bn_eps, [True, True, True], out0=dx, out1=self.G[f"{pre}.weight"],
                                out2=self.G[f"{pre}.bias"])
        return dx

    def _buffers(self, B: int) -> dict[str, torch.Tensor]:
        """Activation buffers for batch size B; the trailing column of ones multiplies the bias rows."""
        if self._buf_B != B:
            h1, h2, nu, dt = self.h1, self.h2, self.nu, self.dtype
            with torch.inference_mode(False):  # ordinary tensors, usable with or without inference mode
                self._buf = {k: torch.ones(B, n, dtype=dt) for k, n in (
                    ("ga_t", h1 + nu + 1), ("ga", h1 + nu + 1), ("gp", h1 + nu + 1),
                    ("x2_t", h2 + 1), ("g2_t", h2 + 1), ("g2", h2 + 1), ("x2", h2 + 1))}
                self._buf.update({k: torch.empty(B, n, dtype=dt) for k, n in (("dz1", h1), ("d1", h1), ("d2", h2))})
            self._buf_B = B
        return self._buf

    # --- one update of Algorithm 1 (lines 13–24) -------------------------------------------------
    def update(self, b: Batch) -> None:
        with torch.no_grad():
            self._update(b.s, b.a, b.r.reshape(-1, 1), b.s2)

    def _update(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s2: torch.Tensor) -> None:
        """``s``, ``s2`` (B, ns), ``a`` (B, nu), ``r`` (B, 1); see ``networks`` for the semantics."""
        cfg, P, T, G = self.cfg, self.P, self.T, self.G
        B, h1, h2, nu = s.shape[0], self.h1, self.h2, self.nu
        buf = self._buffers(B)
        ga_t, ga, gp, x2_t, g2_t, g2, x2 = (buf[k] for k in ("ga_t", "ga", "gp", "x2_t", "g2_t", "g2", "x2"))

        # 1. target y = r + γ Q'(s', μ'(s'))  (eq. 19), target networks in "eval" mode
        h = self._bn(s2 @ T["actor.l1.wt"], T, "actor.bn1", "eval")[0].relu_()
        torch.clamp_min(self._bn(h @ T["actor.l2.wt"], T, "actor.bn2", "eval")[0], 0.0, out=x2_t[:, :h2])
        torch.mm(x2_t, T["actor.l3.wt"], out=ga_t[:, h1:h1 + nu])                    # μ'(s') → critic input
        torch.clamp_min(self._bn(s2 @ T["critic.l1.wt"], T, "critic.bn1", "eval")[0], 0.0, out=ga_t[:, :h1])
        torch.clamp_min(ga_t @ T["critic.l2.wt"], 0.0, out=g2_t[:, :h2])
        y = torch.addmm(r, g2_t, T["critic.l3.wt"], alpha=cfg.gamma)                 # (B, 1)

        # 2. critic: Adam on mean((Q(s, a) − y)²) + L2, "train" mode (eq. 19, Alg. 1 line 16)
        z1 = s @ P["critic.l1.wt"]
        bn = self._bn(z1, P, "critic.bn1", "train")
        g1 = torch.clamp_min(bn[0], 0.0, out=ga[:, :h1])
        ga[:, h1:h1 + nu].copy_(a)
        g2h = torch.clamp_min(ga @ P["critic.l2.wt"], 0.0, out=g2[:, :h2])
        dq = torch.addmm(y, g2, P["critic.l3.wt"], beta=-2.0 / B, alpha=2.0 / B)     # ∂ mean((Q − y)²)/∂Q
        torch.mm(g2.t(), dq, out=G["critic.l3.wt"])                                   # incl. bias row
        dg2 = _relu_backward(dq @ P["critic.l3.wt"][:h2].t(), g2h, 0)
        torch.mm(ga.t(), dg2, out=G["critic.l2.wt"])
        dg1 = _relu_backward(dg2 @ P["critic.l2.wt"][:h1].t(), g1, 0)
        dz1 = self._bn_backward(dg1, z1, "critic.bn1", bn, buf["dz1"])
        torch.mm(s.t(), dz1, out=G["critic.l1.wt"])
        self._adam("critic", cfg.critic_lr, cfg.critic_weight_decay)
        if self.split_soft_update:  # the critic's target, while its parameters are in cache (step 4)
            sl = self._slices["critic"]
            self.theta_t[sl].lerp_(self.theta[sl], cfg.tau)

        # 3. actor: p = μ(s) ("train"); ∇_p = ∂Q(s, p)/∂p with the updated critic ("batch");
        #    eq. 21; ascent on Q (eq. 20, Alg. 1 lines 17–19)
        y1 = s @ P["actor.l1.wt"]
        bn1 = self._bn(y1, P, "actor.bn1", "train")
        x1 = bn1[0].relu_()
        y2 = x1 @ P["actor.l2.wt"]
        bn2 = self._bn(y2, P, "actor.bn2", "train")
        x2h = torch.clamp_min(bn2[0], 0.0, out=x2[:, :h2])
        p = torch.mm(x2, P["actor.l3.wt"], out=gp[:, h1:h1 + nu])                      # (B, nu), into Q's input
        torch.clamp_min(self._bn(s @ P["critic.l1.wt"], P, "critic.bn1", "batch")[0], 0.0, out=gp[:, :h1])
        u2 = gp @ P["critic.l2.wt"]
        dq_du2 = _relu_backward(P["critic.l3.wt"][:h2].t().expand(B, h2), u2, 0)       # ∂Q_i/∂u2_i
        # ∇_p = ∂Q_i/∂p_i, scaled at once by c = −1/(2B) (p is a dummy input, beta = 0)
        c_grad_p = torch.addmm(p, dq_du2, P["critic.l2.wt"][h1:h1 + nu].t(), beta=0.0, alpha=-0.5 / B)
        # eq. 21 with bounds ±1 (networks.invert_gradients): ∇' = ∇·(1 ∓ p)/2 = (∇ − |∇|·p)/2; the surrogate's
        # derivative ∂(−mean(∇'·p))/∂p = −∇'/B = c·∇ − c·|∇|·p = c∇ + |c∇|·p   (c < 0)
        dp = torch.addcmul(c_grad_p, c_grad_p.abs(), p)
        torch.mm(x2.t(), dp, out=G["actor.l3.wt"])                                     # incl. bias row
        d = _relu_backward(dp @ P["actor.l3.wt"][:h2].t(), x2h, 0)
        d = self._bn_backward(d, y2, "actor.bn2", bn2, buf["d2"])
        torch.mm(x1.t(), d, out=G["actor.l2.wt"])
        d = _relu_backward(d @ P["actor.l2.wt"].t(), x1, 0)
        d = self._bn_backward(d, y1, "actor.bn1", bn1, buf["d1"])
        torch.mm(s.t(), d, out=G["actor.l1.wt"])
        self._adam("actor", cfg.actor_lr, cfg.actor_weight_decay)

        # 4. targets θ' ← τθ + (1 − τ)θ' — weights and running statistics (Alg. 1 lines 21–24)
        if self.split_soft_update:  # critic part already done after its Adam step (cache-hot); same numbers
            sl = self._slices["actor"]
            self.theta_t[sl].lerp_(self.theta[sl], cfg.tau)
            sl = self._slices["buffers"]
            self.theta_t[sl].lerp_(self.theta[sl], cfg.tau)
        else:
            self.theta_t.lerp_(self.theta, cfg.tau)
        self.updates += 1

    def _adam(self, net: str, lr: float, weight_decay: float) -> None:
        sl, cfg = self._slices[net], self.cfg
        adam_step_(self.theta[sl], self.grad[sl], self.adam_m[sl], self.adam_v[sl], self.adam_step[net], lr=lr,
                   beta1=cfg.adam_beta1, beta2=cfg.adam_beta2, eps=cfg.adam_eps, weight_decay=weight_decay)
