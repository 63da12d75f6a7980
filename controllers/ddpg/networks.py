"""The readable reference: actor and critic as torch modules and one DDPG update with autograd.

This is the definition; ``fast.py`` computes exactly the same update with a hand-written
forward/backward (checked against this to 1e−5 in ``tests/test_ddpg.py``).

Networks (§5: two hidden layers, 400 and 300 ReLU units, batch normalised, Adam).  Where the
batch norm sits is not in the paper; we follow Lillicrap et al. (2016, §7: "batch normalization
… all layers of the μ network and all layers of the Q network prior to the action input"):

    actor   μ(s):   s → Linear(ns, 400) → BN → ReLU → Linear(400, 300) → BN → ReLU → Linear(300, nu) = z
    critic  Q(s,a): s → Linear(ns, 400) → BN → ReLU ─┬→ Linear(400 + nu, 300) → ReLU → Linear(300, 1) = Q
                                              a ──────┘   (the action enters the second layer)

A linear layer followed by BN has no bias (BN's shift β replaces it).  ``s`` is the normalised
state and ``z``/``a`` the normalised action (``u = u_mid + u_half·z``, bounds at ±1, see
``agent.Scaling``); Q is in reward units.

Batch-norm modes (one place, used identically by the fast path):
  * ``"train"`` — batch statistics, running statistics updated (momentum ``bn_momentum``,
    unbiased variance as ``torch.nn.BatchNorm1d``);
  * ``"batch"`` — batch statistics, running statistics untouched;
  * ``"eval"`` — running statistics (what the policy uses when acting, folded into the linear
    layers by ``fold_policy``, for either implementation).
One update (Algorithm 1 lines 13–24):
  1. target (eq. 19): ``y = r + γ·Q'(s', μ'(s'))`` with the target actor and target critic in
     ``"eval"`` mode (their running statistics are soft-updated copies, like their weights);
     every transition bootstraps — episode ends (200 steps or the §8.1 hold rule) are not plant
     terminations;
  2. critic (eq. 19, Alg. 1 line 16): Adam on ``mean((Q(s, a) − y)²)`` + L2 ``λ_c·θ`` (Adam's
     coupled weight decay), critic in ``"train"`` mode;
  3. actor (eq. 20, 21, Alg. 1 lines 17–19): ``p = μ(s)`` in ``"train"`` mode; ``∇_p = ∂Q(s, p)/∂p``
     from the *updated* critic in ``"batch"`` mode; ∇_p inverted by eq. 21; ascent on Q, i.e.
     Adam on the surrogate loss ``−mean(∇_p' · μ(s))`` with ∇_p' held constant;
  4. targets (Alg. 1 lines 21–24): ``θ' ← τθ + (1 − τ)θ'`` for weights *and* running statistics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..matmul import matmul

__all__ = ["Actor", "Critic", "setup_torch", "batch_norm", "invert_gradients", "init_networks", "soft_update_",
           "ReferenceDDPG", "Batch", "fold_policy"]


@dataclass
class Batch:
    """A minibatch in network units: ``s``, ``s2`` (B, ns) normalised states, ``a`` (B, nu)
    normalised actions, ``r`` (B, 1) or (B,) rewards."""

    s: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor
    s2: torch.Tensor


def batch_norm(x: torch.Tensor, bn: nn.BatchNorm1d, mode: str) -> torch.Tensor:
    """Batch norm of ``x`` (B, n) in ``mode`` ``"train"`` | ``"batch"`` | ``"eval"`` (module docstring)."""
    if mode == "train":
        return F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, True, bn.momentum, bn.eps)
    if mode == "batch":
        return F.batch_norm(x, None, None, bn.weight, bn.bias, True, 0.0, bn.eps)
    if mode == "eval":
        return F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps)
    raise ValueError(f"batch-norm mode {mode!r} is unknown; allowed: ['batch', 'eval', 'train']")


class _StateInput(nn.Module):
    """The first layer of both networks: ``s → Linear(ns, h1) (no bias) → BN → ReLU``."""

    def __init__(self, ns: int, h1: int, bn_momentum: float, bn_eps: float) -> None:
        super().__init__()
        self.l1 = nn.Linear(ns, h1, bias=False)
        self.bn1 = nn.BatchNorm1d(h1, eps=bn_eps, momentum=bn_momentum)

    def first_layer(self, s: torch.Tensor, bn: str) -> torch.Tensor:
        return F.relu(batch_norm(self.l1(s), self.bn1, bn))


class Actor(_StateInput):
    """μ(s) → z, the action in normalised units (linear output layer)."""

    def __init__(self, ns: int, nu: int, hidden: tuple[int, int] = (400, 300), bn_momentum: float = 0.01,
                 bn_eps: float = 1e-5) -> None:
        h1, h2 = hidden
        super().__init__(ns, h1, bn_momentum, bn_eps)
        self.l2 = nn.Linear(h1, h2, bias=False)
        self.bn2 = nn.BatchNorm1d(h2, eps=bn_eps, momentum=bn_momentum)
        self.l3 = nn.Linear(h2, nu)

    def forward(self, s: torch.Tensor, bn: str = "eval") -> torch.Tensor:
        h2 = F.relu(batch_norm(self.l2(self.first_layer(s, bn)), self.bn2, bn))
        return self.l3(h2)


class Critic(_StateInput):
    """Q(s, a) in reward units; the normalised action enters the second layer."""

    def __init__(self, ns: int, nu: int, hidden: tuple[int, int] = (400, 300), bn_momentum: float = 0.01,
                 bn_eps: float = 1e-5) -> None:
        h1, h2 = hidden
        super().__init__(ns, h1, bn_momentum, bn_eps)
        self.l2 = nn.Linear(h1 + nu, h2)
        self.l3 = nn.Linear(h2, 1)

    def forward(self, s: torch.Tensor, a: torch.Tensor, bn: str = "eval") -> torch.Tensor:
        g2 = F.relu(self.l2(torch.cat([self.first_layer(s, bn), a], dim=1)))
        return self.l3(g2)[:, 0]


def init_networks(actor: Actor, critic: Critic, generator: torch.Generator, final_init: float = 3e-3) -> None:
    """Lillicrap et al. initialisation from ``generator``: hidden layers ``U(±1/√fan_in)``, output
    layers ``U(±final_init)``; batch norm γ = 1, β = 0, running mean 0, variance 1."""
    with torch.no_grad():
        for net in (actor, critic):
            for lin in (net.l1, net.l2, net.l3):
                bound = final_init if lin is net.l3 else 1.0 / math.sqrt(lin.in_features)
                lin.weight.uniform_(-bound, bound, generator=generator)
                if lin.bias is not None:
                    lin.bias.uniform_(-bound, bound, generator=generator)
            for m in net.modules():
                if isinstance(m, nn.BatchNorm1d):
                    m.reset_parameters()


def invert_gradients(grad: torch.Tensor, p: torch.Tensor, p_min: float = -1.0, p_max: float = 1.0) -> torch.Tensor:
    """Eq. 21 (Hausknecht & Stone's inverting gradients) for ascent on Q.

    ``grad`` = ∂Q/∂p at the actor's current action ``p`` (same shape).  Where the gradient
    suggests increasing p (``grad > 0``) it is scaled by ``(p_max − p)/(p_max − p_min)``, else by
    ``(p − p_min)/(p_max − p_min)``: it shrinks to 0 at the bound it points to and changes sign
    (pushes back) beyond it.  Here in normalised action units, bounds ±1."""
    span = p_max - p_min
    return grad * torch.where(grad > 0, (p_max - p) / span, (p - p_min) / span)  # eq. 21


def soft_update_(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Alg. 1 lines 21–24: ``θ' ← τθ + (1 − τ)θ'`` for every parameter and running statistic."""
    with torch.no_grad():
        for (name, t), o in zip(target.state_dict().items(), online.state_dict().values()):
            if t.is_floating_point():
                t.lerp_(o, tau)


class ReferenceDDPG:
    """Actor, critic, their targets and Adam optimisers; :meth:`update` is one step of Algorithm 1
    written with autograd (the definition the fast path is checked against)."""

    def __init__(self, ns: int, nu: int, cfg, generator: torch.Generator, dtype: torch.dtype = torch.float32) -> None:
        kw = dict(hidden=tuple(cfg.hidden), bn_momentum=cfg.bn_momentum, bn_eps=cfg.bn_eps)
        self.cfg = cfg
        self.actor, self.critic = Actor(ns, nu, **kw), Critic(ns, nu, **kw)
        init_networks(self.actor, self.critic, generator, cfg.final_init)
        self.actor_t, self.critic_t = Actor(ns, nu, **kw), Critic(ns, nu, **kw)
        for net in (self.actor, self.critic, self.actor_t, self.critic_t):
            net.to(dtype)
        self.actor_t.load_state_dict(self.actor.state_dict())
        self.critic_t.load_state_dict(self.critic.state_dict())
        betas = (cfg.adam_beta1, cfg.adam_beta2)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, betas=betas, eps=cfg.adam_eps,
                                          weight_decay=cfg.actor_weight_decay, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, betas=betas, eps=cfg.adam_eps,
                                           weight_decay=cfg.critic_weight_decay, fused=True)
        self.updates = 0

    def update(self, b: Batch) -> dict[str, float]:
        cfg = self.cfg
        # 1. target, eq. 19 (Alg. 1 line 14): y = r + γ Q'(s', μ'(s'))
        with torch.no_grad():
            y = b.r.reshape(-1) + cfg.gamma * self.critic_t(b.s2, self.actor_t(b.s2, bn="eval"), bn="eval")
        # 2. critic, eq. 19 (Alg. 1 lines 15–16); L2 via Adam weight_decay
        q = self.critic(b.s, b.a, bn="train")
        critic_loss = ((q - y) ** 2).mean()
        self.critic_opt.zero_grad(set_to_none=False)
        critic_loss.backward()
        self.critic_opt.step()
        # 3. actor, eq. 20–21 (Alg. 1 lines 17–19)
        p = self.actor(b.s, bn="train")
        p_const = p.detach().requires_grad_(True)
        q_pi = self.critic(b.s, p_const, bn="batch")
        (grad_p,) = torch.autograd.grad(q_pi.sum(), p_const)        # ∇_p = ∂Q(s, p)/∂p per sample
        grad_p = invert_gradients(grad_p, p.detach())               # eq. 21
        actor_loss = -(grad_p * p).sum() / p.shape[0]               # ascent on Q along ∇_p'
        self.actor_opt.zero_grad(set_to_none=False)
        actor_loss.backward()
        self.actor_opt.step()
        # 4. targets (Alg. 1 lines 21–24)
        soft_update_(self.actor_t, self.actor, cfg.tau)
        soft_update_(self.critic_t, self.critic, cfg.tau)
        self.updates += 1
        return {"critic_loss": float(critic_loss.detach()), "q_mean": float(q_pi.detach().mean())}

    def actor_params(self) -> dict[str, torch.Tensor]:
        """The online actor in ``fold_policy``'s layout (copies)."""
        sd = {k: v.detach() for k, v in self.actor.state_dict().items()}
        out = {"l1.wt": sd["l1.weight"].t().contiguous(), "l2.wt": sd["l2.weight"].t().contiguous(),
               "l3.wt": torch.cat([sd["l3.weight"].t(), sd["l3.bias"][None]])}
        for i in (1, 2):
            out.update({f"bn{i}.{k}": sd[f"bn{i}.{k}"] for k in ("weight", "bias", "running_mean", "running_var")})
        return out


def fold_policy(actor: Mapping[str, torch.Tensor], bn_eps: float, scaling) -> list[tuple[np.ndarray, np.ndarray]]:
    """The actor in ``"eval"`` mode as the three affine layers the numpy policy evaluates, in
    physical units: batch norm folded in, ``BN(Wᵀx) = (W·k)ᵀx + (β − μ·k)`` with ``k = γ/√(σ² + ε)``;
    the input normalisation ``s = (x − c)/h`` (``scaling.s_centre``, ``s_half``) into the first layer
    and the action map ``u = u_mid + M·z`` (``scaling.M``) into the last.  Returns ``[(W, b)] × 3``,
    float32 numpy, ``W`` as (in, out): ``u = W3ᵀ relu(W2ᵀ relu(W1ᵀ x + b1) + b2) + b3``.

    ``actor``: the layout of ``fast.FastDDPG`` (``FastDDPG.actor_params``,
    ``ReferenceDDPG.actor_params``): ``l1.wt`` (ns, h1), ``l2.wt`` (h1, h2) weights transposed,
    ``l3.wt`` (h2 + 1, nu) with the bias as last row, ``bn{1,2}.weight|bias|running_mean|running_var``.
    Computed in float32 with the same operations whichever implementation holds the weights, so
    equal weights give identical actions."""
    with torch.no_grad():
        f = torch.float32
        sc, sh = torch.as_tensor(scaling.s_centre, dtype=f), torch.as_tensor(scaling.s_half, dtype=f)
        um, M = torch.as_tensor(scaling.u_mid, dtype=f), torch.as_tensor(scaling.M, dtype=f)
        out = []
        W = actor["l1.wt"].to(f) / sh[:, None]                       # s = (x − c)/h
        for i, Wt in ((1, W), (2, actor["l2.wt"].to(f))):
            k = actor[f"bn{i}.weight"].to(f) * (actor[f"bn{i}.running_var"].to(f) + bn_eps).rsqrt()
            b = actor[f"bn{i}.bias"].to(f) - actor[f"bn{i}.running_mean"].to(f) * k
            Wk = Wt * k
            if i == 1:
                b = b - torch.from_numpy(_mm(sc[None], Wk)[0])
            out.append((Wk.numpy(), b.numpy()))
        W3 = actor["l3.wt"].to(f)
        h2 = W3.shape[0] - 1
        out.append((_mm(W3[:h2], M.T), (um + torch.from_numpy(_mm(W3[h2][None], M.T)[0])).numpy()))  # u = u_mid + M·z
        return out


def _mm(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    """``a @ b`` with the portable products (``controllers/matmul.py``), as numpy."""
    return matmul(np.ascontiguousarray(a.numpy()), np.ascontiguousarray(b.numpy()))

def setup_torch() -> None:
    """One thread (the benchmark's budget) and no denormal floats (they made the products ≈ 8×
    slower as training proceeds)."""
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
