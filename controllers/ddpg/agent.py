"""The DDPG agent: scaling to network units, networks + replay + noise, the §8.6 learning
switch, and the numpy policy used for acting.

State (§3.1, §8.4): ``s = ⟨y, y_sp⟩`` — or, with ``state_error``, the paper's other example
``⟨y, y − y_sp⟩`` (§3.1) — optionally followed by the measured disturbances ``d``
(``include_disturbances``, heating coil).  Network inputs are ``(v − centre)/half_width`` per
entry, with the plant's known ranges (ours; ``plant.operating_range()``): outputs *and* setpoints
share the output range, so the tracking error stays a difference of two inputs; the error ``y − y_sp``
(``state_error``) is centred at 0 with half-width ``error_scale`` × the output half-width;
disturbances use their random-walk range.  Actions: ``u = u_mid + u_half·z`` with ``z`` the
actor's linear output, so ``z = ±1`` are the bounds (eq. 21 is applied there).  With
``action_basis="svd"`` (ours): ``u = u_mid + M·z`` with ``M = V·diag(h)``, ``V`` the right singular
vectors of the nominal plant's steady-state gain ``G0 = C(I − A)⁻¹B`` (linearised at the steady
state of ``u_mid``) and ``h_i = Σ_j |V_ji|·u_half_j`` the half-extent of the input box along
``v_i``: each coordinate of ``z`` moves the plant along one singular direction, ``z = ±1`` bound
the box's extent (a rotated rectangle holding the box; the plant clips to the box, §9.2).
"""
from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np
import torch

from plants.linear import static_gains

from ..matmul import gemm, matmul

from .config import DDPGConfig
from .fast import FastDDPG
from .networks import Batch, ReferenceDDPG, fold_policy
from .noise import OUNoise
from .replay import ReplayMemory

__all__ = ["Scaling", "LearningSwitch", "DDPGAgent", "NumpyPolicy"]


@dataclass(frozen=True)
class Scaling:
    """Affine maps between physical units and network units (module docstring)."""

    s_centre: np.ndarray
    s_half: np.ndarray
    u_mid: np.ndarray
    u_half: np.ndarray
    ny: int
    nd: int
    #: network inputs are clipped to ``[−clip, clip]`` (``None``: not clipped; ``DDPGConfig.state_clip``)
    clip: float | None = None
    #: the second block of the state is the error ``y − y_sp`` instead of ``y_sp`` (§3.1)
    error: bool = False
    #: ``u = u_mid + u_map·z`` (``action_basis="svd"``); ``None``: ``u_map = diag(u_half)``
    u_map: np.ndarray | None = None
    #: entries of an offset-free law appended after ``d`` (``DDPGConfig.integral``: the error integral
    #: and the last input change, :class:`controllers.shaping.IntegralObservation`)
    n_extra: int = 0

    @property
    def M(self) -> np.ndarray:
        """The action map ``u − u_mid = M·z`` (nu × nu)."""
        return np.diag(self.u_half) if self.u_map is None else self.u_map

    @classmethod
    def for_plant(cls, plant, include_disturbances: bool, clip: float | None = None, state_error: bool = False,
                  error_scale: float = 1.0, action_basis: str = "box",
                  extra: tuple[np.ndarray, np.ndarray] | None = None) -> "Scaling":
        """``extra``: the bounds ``(lo, hi)`` of entries appended after ``d`` (an offset-free law's)."""
        lo, hi = (np.asarray(v, float) for v in plant.operating_range())   # outputs and setpoints
        parts_lo, parts_hi = [lo, lo], [hi, hi]
        if state_error:   # y − y_sp: centre 0, half-width error_scale·(hi − lo)/2
            half = float(error_scale) * (hi - lo) / 2
            parts_lo[1], parts_hi[1] = -half, half
        nd = 0
        if include_disturbances:
            parts_lo.append(np.asarray(plant.d_min, float))
            parts_hi.append(np.asarray(plant.d_max, float))
            nd = plant.nd
        n_extra = 0
        if extra is not None:
            parts_lo.append(np.asarray(extra[0], float))
            parts_hi.append(np.asarray(extra[1], float))
            n_extra = parts_lo[-1].size
        slo, shi = np.concatenate(parts_lo), np.concatenate(parts_hi)
        u_min, u_max = np.asarray(plant.u_min, float), np.asarray(plant.u_max, float)
        u_mid, u_half = (u_min + u_max) / 2, (u_max - u_min) / 2
        if action_basis == "box":
            u_map = None
        elif action_basis == "svd":
            u_map = svd_action_map(plant, u_mid, u_half)
        else:
            raise ValueError(f"action_basis={action_basis!r} is unknown; allowed: ['box', 'svd']")
        return cls((slo + shi) / 2, (shi - slo) / 2, u_mid, u_half, plant.ny, nd, clip, bool(state_error), u_map,
                   n_extra)

    @property
    def ns(self) -> int:
        return self.s_centre.size

    @property
    def nu(self) -> int:
        return self.u_mid.size

    def state(self, y: np.ndarray, y_sp: np.ndarray, d: np.ndarray | None = None,
              extra: np.ndarray | None = None) -> np.ndarray:
        """Physical ``y``, ``y_sp`` (and ``d``, and a law's ``extra`` entries) → normalised state."""
        parts = [y, y_sp] if self.nd == 0 else [y, y_sp, d]
        if self.n_extra:
            parts.append(extra)
        return self.obs(np.concatenate(parts))

    def _clip(self, s: np.ndarray) -> np.ndarray:
        return s if self.clip is None else np.clip(s, -self.clip, self.clip)

    @property
    def x_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The input clip in physical units (``None`` if not clipped)."""
        if self.clip is None:
            return None
        return self.s_centre - self.clip * self.s_half, self.s_centre + self.clip * self.s_half

    def features(self, obs: np.ndarray) -> np.ndarray:
        """``⟨y, y_sp[, d]⟩`` (a ``ProcessControlEnv`` observation) → the state in physical units:
        itself, or ``⟨y, y − y_sp[, d]⟩`` with ``error``."""
        x = np.array(obs, dtype=float)
        if self.error:
            x[self.ny:2 * self.ny] = x[:self.ny] - x[self.ny:2 * self.ny]
        return x

    def obs(self, obs: np.ndarray) -> np.ndarray:
        """A ``ProcessControlEnv`` observation ``⟨y, y_sp[, d]⟩`` → normalised state."""
        return self._clip((self.features(obs) - self.s_centre) / self.s_half)

    def to_delta(self, dz: np.ndarray) -> np.ndarray:
        """A normalised action change (…, nu) → the physical one, ``M·dz``."""
        if self.u_map is None:
            return self.u_half * dz
        dz = np.asarray(dz, dtype=float)
        return matmul(dz.reshape(-1, dz.shape[-1]), self.u_map.T).reshape(dz.shape[:-1] + (self.u_map.shape[0],))

    def to_phys(self, z: np.ndarray) -> np.ndarray:
        """Normalised action(s) ``z`` (…, nu) → physical ``u``."""
        return self.u_mid + self.to_delta(z)

    def to_norm(self, u: np.ndarray) -> np.ndarray:
        """Physical ``u`` (…, nu) → normalised ``z`` (the inverse of :meth:`to_phys`)."""
        du = np.asarray(u, dtype=float) - self.u_mid
        if self.u_map is None:
            return du / self.u_half
        return np.linalg.solve(self.u_map, du.T).T

    def to_dict(self) -> dict:
        return {k: np.asarray(getattr(self, k)).tolist() for k in ("s_centre", "s_half", "u_mid", "u_half")} | {
            "ny": self.ny, "nd": self.nd, "clip": self.clip, "error": self.error,
            "u_map": None if self.u_map is None else self.u_map.tolist()} | (
            {"n_extra": self.n_extra} if self.n_extra else {})


def svd_action_map(plant, u_mid: np.ndarray, u_half: np.ndarray) -> np.ndarray:
    """``M = V·diag(h)`` of ``action_basis="svd"`` (module docstring): ``V`` the right singular
    vectors of the steady-state gain of the plant linearised at the steady state of ``u_mid``
    (nominal disturbances), columns by decreasing singular value, signed so the largest entry is
    positive; ``h_i = Σ_j |V_ji|·u_half_j``."""
    x = plant.steady_state(u_mid)
    G0, _ = static_gains(plant.linearize(x, u_mid))
    _, _, Vt = np.linalg.svd(G0)
    V = Vt.T
    V = V * np.sign(V[np.argmax(np.abs(V), axis=0), np.arange(V.shape[1])])
    return V * matmul(np.abs(V).T, np.asarray(u_half, float).reshape(-1, 1))[:, 0][None, :]


class LearningSwitch:
    """§8.6 learning switch (and §8.7: exploration noise follows it).

    "Once the system tracks the setpoint and has reached a steady state, the learning … can be
    stopped … once the learning is stopped, the … samples are not added to replay memory.  This
    can be attained by comparing the running mean of the output and the setpoint, if the
    difference is less than a negligible amount".  Over the last ``window`` steps:

    * ``statistic="mean"`` (the paper's wording): ``m_off = max_i |mean(y_i) − y_sp,i| / ε_i``,
      the running mean of the output against the setpoint — exploration noise averages out;
    * ``statistic="abs"``: ``m_off = mean(max_i |y_i − y_sp,i| / ε_i)``, the running mean of the
      absolute error (stricter: with noise on, it stays above the noise level).

    Learning turns off when the window is full, at least ``min_steps`` learning steps have passed,
    ``m_off < off`` and the on-condition below does not hold (no flicker).  It turns back on (a plant change, a new setpoint) when the running mean
    absolute error ``mean(max_i |e_i|/ε_i) > on`` — with the noise off that is the policy's own
    tracking error.  ``off < on`` gives hysteresis.

    Persistent offset (ours, ``persist_on`` not None): the large-error rule alone leaves a policy
    whose noise-free error settles anywhere in ``(ε, on·ε]`` off for good (with exploration on,
    ``m_off`` is a 100-step mean of an output that noise moves by several ε, so it falls below
    ``off`` by chance; the noise-free offset shows only after learning stops).  With
    ``persist_on``, learning also turns back on once it has been off for ``persist_window``
    steps and the running mean of ``max_i |e_i|/ε_i`` over those steps — noise-free, after the
    switch — exceeds ``persist_on`` (e.g. 1: the output holds outside the band on average).  The
    off-period is then a test of the deterministic policy.  ``persist_outside`` (ours, None: off):
    learning also turns back on when at least this fraction of those steps have some
    ``|e_i| > ε_i`` — the tracking criterion of ``t_learn``/``t_recover`` (every step within ε), so a
    limit cycle whose peaks leave the band (mean error below ``persist_on``) counts as an offset.
    ``min_on_steps`` (ours, 0: none):
    after learning turns back on, at least this many learning steps before it may turn off.

    Probe (ours, ``probe_every`` not None, needs ``persist_on``): with exploration on, the output
    of a plant with a larger gain moves by ≈ 10ε, and ``m_off < off`` may never hold although the
    deterministic policy already tracks.  So after every ``probe_every`` learning steps (since the
    start, a turn-on or the last probe) learning (and noise) stops for a test: for its first
    ``persist_window`` steps only the persistent-offset rule decides — learning resumes if their
    mean ``max_i |e_i|/ε_i`` exceeds ``persist_on``, else it stays off and the usual rules apply.
    ``probe_abort`` (None: off): a probe that is clearly failing ends early — after this many probe
    steps, learning resumes as soon as their mean ``max_i |e_i|/ε_i`` exceeds ``on``.
    ``probe_after_off`` (False: probes from the start): no probes until learning has turned off
    once — the first learning phase runs as with the §8.6 switch alone, probes serve re-learning."""

    def __init__(self, eps: np.ndarray, window: int, off: float, on: float, min_steps: int = 0,
                 enabled: bool = True, statistic: str = "mean", persist_on: float | None = None,
                 persist_window: int = 100, min_on_steps: int = 0, probe_every: int | None = None,
                 probe_abort: int | None = None, probe_after_off: bool = False,
                 persist_outside: float | None = None) -> None:
        if statistic not in ("mean", "abs"):
            raise ValueError(f"switch statistic {statistic!r} is unknown; allowed: ['abs', 'mean']")
        if persist_window < 1:
            raise ValueError(f"persist_window must be ≥ 1, got {persist_window!r}")
        if probe_every is not None and (probe_every < 1 or persist_on is None):
            raise ValueError(f"probe_every must be ≥ 1 and needs persist_on, got {probe_every!r}, {persist_on!r}")
        if persist_outside is not None and (persist_on is None or not 0.0 < persist_outside <= 1.0):
            raise ValueError(f"persist_outside must lie in (0, 1] and needs persist_on, got {persist_outside!r}, "
                             f"{persist_on!r}")
        self.persist_outside = None if persist_outside is None else float(persist_outside)
        self.probe_every = None if probe_every is None else int(probe_every)
        self.probe_abort = None if probe_abort is None else int(probe_abort)
        self.probe_after_off = bool(probe_after_off)
        self.eps = np.asarray(eps, dtype=float)
        self.window, self.off, self.on, self.min_steps = int(window), float(off), float(on), int(min_steps)
        self.enabled, self.statistic = enabled, statistic
        self.persist_on = None if persist_on is None else float(persist_on)
        self.persist_window, self.min_on_steps = int(persist_window), int(min_on_steps)
        self.reset()

    def reset(self) -> None:
        self.learning = True
        self._abs: collections.deque[float] = collections.deque(maxlen=self.window)
        self._sgn: collections.deque[np.ndarray] = collections.deque(maxlen=self.window)
        self._sum_abs = 0.0
        self._sum_sgn = np.zeros_like(self.eps)
        self.steps_learning = 0
        self.toggles: list[tuple[int, bool]] = []
        self._t = 0
        self._off_abs: collections.deque[float] = collections.deque(maxlen=self.persist_window)
        self._since_on = 0            # learning steps since learning last turned back on
        self.reasons: list[str] = []  # per toggle: "off", "probe", "large" (mean |e| > on) or "persistent"
        self._probing = False         # in the first persist_window steps of a probe
        self.probes_done = 0          # probes whose test window has ended (or that were aborted)
        self.last_probe = float("nan")  # the last one's mean max_i |e_i|/ε_i over its window (so far, if aborted)

    @property
    def probing(self) -> bool:
        """Learning is off for a probe's test window (its first ``persist_window`` steps)."""
        return self._probing

    @property
    def mean_abs(self) -> float:
        """Running mean of ``max_i |e_i|/ε_i``."""
        return self._sum_abs / len(self._abs) if self._abs else float("inf")

    @property
    def mean_signed(self) -> float:
        """``max_i |running mean of e_i| / ε_i``."""
        return float(np.max(np.abs(self._sum_sgn) / len(self._sgn))) if self._sgn else float("inf")

    @property
    def mean_abs_off(self) -> float:
        """Running mean of ``max_i |e_i|/ε_i`` over the last ``persist_window`` steps since learning
        turned off (``nan`` while learning)."""
        return float(np.mean(self._off_abs)) if self._off_abs and not self.learning else float("nan")

    def _persistent(self) -> bool:
        """The full off-window holds a persistent offset: its mean ``max_i |e_i|/ε_i`` exceeds
        ``persist_on``, or (``persist_outside``) at least that fraction of its steps lie outside ε."""
        w = self._off_abs
        if sum(w) / len(w) > self.persist_on:
            return True
        return self.persist_outside is not None and sum(a > 1.0 for a in w) >= self.persist_outside * len(w)

    def _record_probe(self) -> None:
        """A probe's test ends (its window full, or aborted): count it, keep its mean max_i |e_i|/ε_i."""
        self.probes_done += 1
        self.last_probe = sum(self._off_abs) / len(self._off_abs)

    def _toggle(self, learning: bool, reason: str) -> None:
        self.learning = learning
        self.toggles.append((self._t, learning))
        self.reasons.append(reason)
        self._off_abs.clear()
        self._since_on = 0
        self._probing = reason == "probe"

    def update(self, y: np.ndarray, y_sp: np.ndarray) -> bool:
        """Feed one measurement; returns whether learning is on for the next step."""
        e = (np.asarray(y, dtype=float) - np.asarray(y_sp, dtype=float)) / self.eps
        a = float(np.max(np.abs(e)))
        if len(self._abs) == self.window:
            self._sum_abs -= self._abs[0]
            self._sum_sgn = self._sum_sgn - self._sgn[0]
        self._abs.append(a)
        self._sgn.append(e)
        self._sum_abs += a
        self._sum_sgn = self._sum_sgn + e
        self._t += 1
        if self.learning:
            self.steps_learning += 1
            self._since_on += 1
        else:
            self._off_abs.append(a)
        if not self.enabled:
            return self.learning
        m_off = self.mean_signed if self.statistic == "mean" else self.mean_abs
        re_on = len(self.toggles) > 0   # learning has been turned back on at least once
        persist_full = self.persist_on is not None and len(self._off_abs) == self.persist_window
        if not self.learning and self._probing and persist_full:
            self._record_probe()
        if (self.learning and len(self._abs) == self.window and self.steps_learning >= self.min_steps
                and m_off < self.off and self.mean_abs <= self.on
                and (not re_on or self._since_on >= self.min_on_steps)):
            self._toggle(False, "off")
        elif (self.learning and self.probe_every is not None and self._since_on >= self.probe_every
              and self.steps_learning >= self.min_steps and (re_on or not self.probe_after_off)):
            self._toggle(False, "probe")
        elif (not self.learning and self._probing and not persist_full and self.probe_abort is not None
              and len(self._off_abs) >= self.probe_abort and sum(self._off_abs) / len(self._off_abs) > self.on):
            self._record_probe()          # a probe failing clearly: stop it early (its result so far)
            self._toggle(True, "large")
        elif not self.learning and self._probing and not persist_full:
            pass                        # a probe's test window: only the persistent rule, at its end
        elif not self.learning and self.mean_abs > self.on:
            self._toggle(True, "large")
        elif not self.learning and persist_full and self._persistent():
            self._toggle(True, "persistent")
        else:
            if persist_full:
                self._probing = False
        return self.learning


class NumpyPolicy:
    """The deterministic actor for acting: batch norm (eval mode), the input normalisation and
    the action scaling folded into three affine layers, evaluated in numpy float32:
    ``u = W3ᵀ relu(W2ᵀ relu(W1ᵀ x + b1) + b2) + b3`` with ``x = ⟨y, y_sp[, d]⟩`` (``⟨y, y − y_sp[, d]⟩``
    with ``Scaling.error``) in physical units."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], scaling: Scaling) -> None:
        """``layers``: ``[(W, b)] × 3`` in physical units, ``W`` as (in, out), float32
        (``networks.fold_policy``)."""
        f32 = np.float32
        (self.W1, self.b1), (self.W2, self.b2), (self.W3, self.b3) = (
            (np.ascontiguousarray(W, f32), np.ascontiguousarray(b, f32)) for W, b in layers)
        self.nd = scaling.nd
        xb = scaling.x_bounds
        self._xlo, self._xhi = (None, None) if xb is None else (xb[0].astype(f32), xb[1].astype(f32))
        # (1, n) rows for the portable products (controllers/matmul.py): the same actions on every CPU
        self._x2, self._h, self._h2, self._u = (np.empty((1, n), f32) for n in (
            scaling.ns, self.W1.shape[1], self.W2.shape[1], self.W3.shape[1]))
        self._x = self._x2[0]
        self._ny = scaling.ny
        self._error = scaling.error
        self._e0 = 2 * scaling.ny + scaling.nd     # where a law's extra entries start

    def load_folded(self, layers: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Overwrite the weights in place with ``networks.fold_policy`` output of the same shapes.
        The online learner refreshes its policy after every update; reusing the buffers avoids a
        new ≈ 0.5 MB policy per update (online ``act`` median 53–57 → ≈ 50 µs; the rest is the
        cache the updates evict)."""
        for (W, b), dst in zip(layers, ((self.W1, self.b1), (self.W2, self.b2), (self.W3, self.b3))):
            if W.shape != dst[0].shape or b.shape != dst[1].shape:
                raise ValueError(f"folded layer shapes {W.shape}, {b.shape} do not match {dst[0].shape}, {dst[1].shape}")
            np.copyto(dst[0], W)
            np.copyto(dst[1], b)

    def __call__(self, y: np.ndarray, y_sp: np.ndarray, d: np.ndarray | None = None,
                 extra: np.ndarray | None = None) -> np.ndarray:
        x, ny = self._x, self._ny
        x[:ny] = y
        if self._error:
            np.subtract(y, y_sp, out=x[ny:2 * ny])
        else:
            x[ny:2 * ny] = y_sp
        if self.nd:
            x[2 * ny:2 * ny + self.nd] = d
        if extra is not None:
            x[self._e0:] = extra
        if self._xlo is not None:
            np.clip(x, self._xlo, self._xhi, out=x)
        h, h2, u = self._h, self._h2, self._u
        gemm(self._x2, self.W1, h)
        h += self.b1
        np.maximum(h, 0.0, out=h)
        gemm(h, self.W2, h2)
        h2 += self.b2
        np.maximum(h2, 0.0, out=h2)
        gemm(h2, self.W3, u)
        u += self.b3
        return u[0].astype(np.float64)


class DDPGAgent:
    """Networks (fast or reference implementation), replay memory, OU noise and scaling.

    Random streams (all from ``cfg.seed``): one ``torch.Generator`` for the network
    initialisation and minibatch sampling, one ``numpy`` Generator for warm-up actions and noise."""

    def __init__(self, scaling: Scaling, cfg: DDPGConfig, implementation: str = "fast") -> None:
        self.scaling, self.cfg = scaling, cfg
        ss = np.random.SeedSequence(cfg.seed)
        t_seed, n_seed, e_seed = (int(c.generate_state(1)[0]) for c in ss.spawn(3))
        self.torch_gen = torch.Generator().manual_seed(t_seed)
        self.rng = np.random.default_rng(n_seed)
        self.env_seed = e_seed
        ns, nu = scaling.ns, scaling.nu
        if implementation == "fast":
            self.learner = FastDDPG(ns, nu, cfg, self.torch_gen)
        elif implementation == "reference" and cfg.precision != "fp32":
            raise ValueError(f"precision={cfg.precision!r} is implemented by the fast implementation only")
        elif implementation == "reference":
            self.learner = ReferenceDDPG(ns, nu, cfg, self.torch_gen)
        else:
            raise ValueError(f"implementation={implementation!r} is unknown; allowed: ['fast', 'reference']")
        self.implementation = implementation
        self.replay = ReplayMemory(cfg.replay_size, ns, nu, self.torch_gen,
                                   filter_tol=cfg.filter_tol if cfg.replay_filter else None)
        self.noise = OUNoise(nu, cfg.noise_theta, cfg.noise_sigma, self.rng)
        self.updates = 0

    def reseed(self, stream: int) -> None:
        """Restart the random streams (minibatch sampling, noise, warm-up actions) from
        ``(cfg.seed, stream)``.  The pretrained plant_change variant does this when its online run
        starts, so it draws the same numbers whether its siso training ran in this process or was
        loaded from a checkpoint (``cache_dir``)."""
        ss = np.random.SeedSequence([self.cfg.seed, int(stream)])
        t_seed, n_seed = (int(c.generate_state(1)[0]) for c in ss.spawn(2))
        self.torch_gen.manual_seed(t_seed)            # shared with the replay memory
        self.rng = np.random.default_rng(n_seed)
        self.noise.rng = self.rng

    # --- acting -----------------------------------------------------------------------------
    def policy_z(self, s: np.ndarray) -> np.ndarray:
        """Deterministic μ(s), normalised units, for one normalised state (torch, eval mode)."""
        st = torch.as_tensor(s, dtype=torch.float32).reshape(1, -1)
        if isinstance(self.learner, FastDDPG):
            z = self.learner.policy(st)
        else:
            with torch.no_grad():
                z = self.learner.actor(st, bn="eval")
        return z.numpy()[0].astype(np.float64)

    def random_z(self) -> np.ndarray:
        """A warm-up action (Alg. 1 line 2, "random policies"): uniform over the input box (with
        ``action_basis="svd"`` drawn in physical units and mapped to ``z``)."""
        z = self.rng.uniform(-1.0, 1.0, self.scaling.nu)
        sc = self.scaling
        return z if sc.u_map is None else sc.to_norm(sc.u_mid + sc.u_half * z)

    def folded_policy(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The current actor folded for acting (``networks.fold_policy``; same values from either
        implementation holding the same weights)."""
        return fold_policy(self.learner.actor_params(), self.cfg.bn_eps, self.scaling)

    def numpy_policy(self) -> NumpyPolicy:
        return NumpyPolicy(self.folded_policy(), self.scaling)

    def refresh_policy(self, policy: NumpyPolicy | None) -> NumpyPolicy:
        """The current actor as a ``NumpyPolicy``, written into ``policy``'s buffers (same values
        as a new ``numpy_policy()``); a new one if ``policy`` is ``None``."""
        if policy is None:
            return self.numpy_policy()
        policy.load_folded(self.folded_policy())
        return policy

    # --- learning ---------------------------------------------------------------------------
    def store(self, s: np.ndarray, a: np.ndarray, r: float, s2: np.ndarray) -> bool:
        return self.replay.add(s, a, r, s2)

    def learn(self, n_updates: int = 1, recent: int | None = None) -> int:
        """``n_updates`` minibatch updates (Alg. 1 lines 13–24) if the replay holds a minibatch.
        ``recent`` (online runs, ``DDPGConfig.online_recent``): draw the minibatches from the
        ``recent`` most recently stored transitions only (``None``: the whole memory, Alg. 1)."""
        if len(self.replay) < self.cfg.batch_size:
            return 0
        for _ in range(n_updates):
            if recent is None:
                batch = self.replay.sample(self.cfg.batch_size)
            else:
                batch = self.sample_recent(self.cfg.batch_size, recent)
            self.learner.update(batch)
        self.updates += n_updates
        return n_updates

    def sample_recent(self, batch_size: int, recent: int) -> Batch:
        """A uniform minibatch (with replacement) of the ``recent`` most recently stored transitions
        (all of them if fewer), drawn from the replay memory's generator."""
        rm = self.replay
        k = min(int(recent), rm.size)
        back = torch.randint(0, k, (batch_size,), generator=rm.generator)
        idx = torch.remainder(rm.pos - 1 - back, rm.capacity)
        x = rm.data.index_select(0, idx)
        ns, nu = rm.ns, rm.nu
        return Batch(s=x[:, :ns], a=x[:, ns:ns + nu], r=x[:, ns + nu:ns + nu + 1], s2=x[:, ns + nu + 1:])

    # --- persistence ------------------------------------------------------------------------
    def state_dict(self) -> dict:
        if isinstance(self.learner, FastDDPG):
            learner = self.learner.state_dict()
        else:
            raise ValueError("checkpoints are written from the fast implementation only")
        return {"learner": learner, "replay": self.replay.state_dict(), "updates": self.updates,
                "noise": self.noise.x.tolist()}

    def load_state_dict(self, sd: dict) -> None:
        self.learner.load_state_dict(sd["learner"])
        self.replay.load_state_dict(sd["replay"])
        self.updates = int(sd["updates"])
        self.noise.x = np.asarray(sd["noise"], dtype=float)
