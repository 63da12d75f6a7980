"""Design and tuning of the ``pid`` controller (the procedure is stated in :mod:`controllers.pid`).

Everything here reads only the case's *nominal plant*, its tracking band ``eps``, its training
sampler ``sample_training_episode`` and ``episode_steps`` — never the evaluation scenario
(``segments``, ``setpoints``, ``d``, ``x0``, ``events``).  :func:`tune_pid` is the one entry point;
the pieces (RGA pairing, SIMC model reduction and rules, loop analysis, tuning simulation) are
public so that they can be checked one by one.

python-control builds the plant's LTI object (:meth:`plants.linear.LinearModel.to_lti`), its
frequency response on :data:`OMEGA_DT` (once per linear model, before the search) and the
stability margins of each tuned loop; the per-evaluation closed-loop analysis stays in numpy
(see :func:`loop_analysis`).
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

import control
import numpy as np
import scipy.optimize
import scipy.signal

from plants.linear import static_gains, steady_state_for_output

from .config import PIDConfig
from .law import DecentralisedPID, LoopGains, PIDLoop, StaticModel

if TYPE_CHECKING:  # pragma: no cover
    from plants.base import Plant
    from plants.cases import TrainingEpisode
    from plants.linear import LinearModel

__all__ = [
    "OMEGA_DT", "SIMCModel", "TunedGains", "rga", "choose_pairing", "static_model", "simc_model", "simc_gains",
    "plant_frequency_response", "loop_analysis", "loop_transfer_function", "loop_margins", "tuning_episodes",
    "simulate_episodes", "build_law", "tune_pid", "robustness_models",
]

#: frequency grid of the sensitivity peak, ω·dt in rad/sample, from far below the slowest plant
#: mode (the column's 75-sample time constant and its 1/0.014 low-gain direction) up to Nyquist
OMEGA_DT = np.logspace(-5, math.log10(math.pi), 400)
#: cost given to gains whose linear closed loop is unstable (no simulation is run for them)
UNSTABLE_COST = 1e9


# --- steady state, pairing ---------------------------------------------------------------------

def rga(G0: np.ndarray) -> np.ndarray:
    """Relative gain array ``Λ = G0 ∘ (G0⁻¹)ᵀ`` of a square steady-state gain matrix."""
    G0 = np.asarray(G0, dtype=float)
    return G0 * np.linalg.inv(G0).T


def choose_pairing(G0: np.ndarray) -> tuple[int, ...]:
    """Input–output pairing by the RGA rule (Bristol 1966; Skogestad & Postlethwaite 2005, §10.6):
    among the permutations whose paired RGA elements are all positive, the one whose elements are
    closest to 1 (least Σ|λ − 1|).  Returns ``pairing[j]`` = output closed by input ``j``."""
    lam = rga(G0)
    n = lam.shape[0]
    best: tuple[float, tuple[int, ...]] | None = None
    for perm in itertools.permutations(range(n)):  # perm[j] = output of input j
        vals = [lam[perm[j], j] for j in range(n)]
        if min(vals) <= 0.0:
            continue
        score = sum(abs(v - 1.0) for v in vals)
        if best is None or score < best[0]:
            best = (score, perm)
    if best is None:
        raise ValueError(f"no pairing with positive RGA elements exists; RGA = {lam.tolist()}")
    return best[1]


def static_model(plant: "Plant", lm: "LinearModel") -> StaticModel:
    """The steady-state map used for the bumpless start, from the design linearisation
    (gains from :func:`plants.linear.static_gains`)."""
    G0, Gd0 = static_gains(lm)
    return StaticModel(u_op=lm.u_op.copy(), y_op=plant.output(lm.x_op), d_op=lm.d_op.copy(), G0=G0, Gd0=Gd0)


# --- SIMC --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SIMCModel:
    """Reduced model ``k·e^{−θs}/((τ1 s + 1)(τ2 s + 1))`` of one channel (τ2 = 0: first order),
    time in plant time units; ``notes`` lists the reduction steps taken."""

    k: float
    tau1: float
    tau2: float
    theta: float
    notes: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {"k": self.k, "tau1": self.tau1, "tau2": self.tau2, "theta": self.theta, "notes": list(self.notes)}


def _continuous_time_constant(p: complex, dt: float) -> float:
    """Time constant of the continuous mode sampled as discrete pole/zero ``p`` (|p| < 1)."""
    return -dt / math.log(abs(p))


def simc_model(lm: "LinearModel", out: int, inp: int, second_order: bool) -> SIMCModel:
    """SIMC model reduction (Skogestad 2003, "Simple analytic rules for model reduction and PID
    controller tuning", J. Process Control 13:291) of the channel ``inp → out`` of a discrete
    linear model with sample time ``dt``:

    1. poles ``p`` and zeros ``z`` of the channel's transfer function (pole–zero pairs closer than
       1e−6 cancelled); continuous time constants ``τ = −dt/ln|p|``; a zero in (0, 1) is a LHP
       zero ``T0 = −dt/ln z``, a zero > 1 a RHP zero counted as delay ``dt/ln z``; zeros ≤ 0 are
       sampling zeros and are ignored; extra relative degree adds whole samples of delay;
    2. effective delay starts at ``θ0 = dt/2`` (the zero-order hold's half sample, Skogestad 2003
       §6);
    3. each LHP zero is cancelled against the closest larger time constant τ0 by Skogestad's rules
       T1–T3 (eq. 11 of the paper);
    4. the half rule reduces the remaining time constants to first order (PI) or, when
       ``second_order``, to second order (PID).
    """
    dt = lm.dt
    # scipy directly: python-control's ss→tf conversion is this same call without slycot (another with it)
    num, den = scipy.signal.ss2tf(lm.A, lm.B[:, [inp]], lm.C[[out]], np.zeros((1, 1)))
    num = np.trim_zeros(np.real_if_close(num[0]), "f")
    den = np.asarray(den, dtype=float)
    zeros = list(np.roots(num)) if num.size > 1 else []
    poles = list(np.roots(den))
    for zz in list(zeros):  # cancel (numerically) coinciding pole-zero pairs
        for pp in poles:
            if abs(zz - pp) < 1e-6 * max(1.0, abs(pp)):
                zeros.remove(zz)
                poles.remove(pp)
                break
    k = float(np.real(np.polyval(num, 1.0) / np.polyval(den, 1.0)))
    notes: list[str] = []
    theta = 0.5 * dt
    rel_degree = len(poles) - len(zeros)
    if rel_degree > 1:
        theta += (rel_degree - 1) * dt
        notes.append(f"relative degree {rel_degree}: +{rel_degree - 1} samples of delay")
    taus = sorted((_continuous_time_constant(p, dt) for p in poles if abs(p) < 1.0), reverse=True)
    if any(abs(p) >= 1.0 for p in poles):
        raise ValueError("SIMC rules here need a stable channel (all poles inside the unit circle)")
    lhp: list[float] = []
    for zz in zeros:
        if abs(np.imag(zz)) > 1e-9 or np.real(zz) <= 0.0:
            notes.append(f"sampling/complex zero {complex(zz):.4g} ignored")
            continue
        zr = float(np.real(zz))
        if zr > 1.0:
            theta += dt / math.log(zr)
            notes.append(f"RHP zero: +{dt / math.log(zr):.4g} delay")
        elif zr < 1.0:
            lhp.append(-dt / math.log(zr))
    for T0 in sorted(lhp, reverse=True):  # Skogestad (2003) eq. 11, rules T1-T3
        larger = [t for t in taus if t >= T0]
        tau0 = min(larger) if larger else max(taus)
        taus.remove(tau0)
        if T0 >= tau0:
            factor = T0 / tau0 if tau0 >= theta else (T0 / theta if T0 >= theta else 1.0)
            notes.append(f"zero T0={T0:.4g} >= tau0={tau0:.4g}: rule T1, factor {factor:.4g}")
        else:
            tau0_t = min(tau0, 5.0 * theta)
            if tau0_t >= T0:
                factor = tau0_t / tau0
                taus.append(tau0_t - T0)
                notes.append(f"zero T0={T0:.4g} < tau0={tau0:.4g}: rule T3")
            else:
                factor = T0 / tau0
                notes.append(f"zero T0={T0:.4g} < tau0={tau0:.4g}: rule T2, factor {factor:.4g}")
        k *= factor
        taus.sort(reverse=True)
    taus += [0.0, 0.0, 0.0]
    if second_order:  # half rule to second order
        tau1, tau2 = taus[0], taus[1] + taus[2] / 2.0
        theta += taus[2] / 2.0 + sum(taus[3:])
    else:  # half rule to first order
        tau1, tau2 = taus[0] + taus[1] / 2.0, 0.0
        theta += taus[1] / 2.0 + sum(taus[2:])
    return SIMCModel(k=k, tau1=tau1, tau2=tau2, theta=theta, notes=tuple(notes))


def simc_gains(model: SIMCModel, tau_c: float) -> LoopGains:
    """SIMC rules (Skogestad 2003, Table 1): ``Kc = τ1/(k(τc + θ))``, ``Ti = min(τ1, 4(τc + θ))``,
    ``Td = τ2`` in the series form, converted to the parallel form of :mod:`controllers.pid.law`
    (``f = 1 + Td/Ti``: ``K = Kc·f``, ``Ti' = Ti·f``, ``Td' = Td/f``)."""
    kc = model.tau1 / (model.k * (tau_c + model.theta))
    ti = min(model.tau1, 4.0 * (tau_c + model.theta))
    td = model.tau2
    f = 1.0 + td / ti
    return LoopGains(kp=kc * f, ti=ti * f, td=td / f)


# --- linear analysis -----------------------------------------------------------------------

def plant_frequency_response(lm: "LinearModel") -> np.ndarray:
    """``G(e^{jω·dt}) = C(e^{jω·dt}I − A)⁻¹B`` on :data:`OMEGA_DT` (ω = OMEGA_DT/dt in rad per plant
    time unit), shape ``(n_ω, ny, nu)``: python-control's frequency response of ``lm.to_lti()``."""
    resp = control.frequency_response(lm.to_lti(), OMEGA_DT / lm.dt, squeeze=False)
    return np.ascontiguousarray(np.moveaxis(resp.complex, 2, 0))


def loop_analysis(models: Sequence["LinearModel"], loops: Sequence[PIDLoop], pairing: Sequence[int],
                  responses: Sequence[np.ndarray] | None = None) -> tuple[float, float]:
    """Spectral radius of the unsaturated closed loop (< 1: stable) and the sensitivity peak
    ``Ms = max_ω σ̄((I + G·C)⁻¹)`` on :data:`OMEGA_DT` (``|1/(1 + L)|`` for one loop), worst case
    over ``models``; ``responses[i]`` is :func:`plant_frequency_response` of ``models[i]``
    (computed here if not given; :func:`tune_pid` computes them once per model).

    Closed-loop state: plant ``x`` and, per loop, the integrator, the derivative state and the
    previous measurement of :class:`PIDLoop` (setpoint zero, no saturation)."""
    rho, ms = 0.0, 0.0
    z = np.exp(1j * OMEGA_DT)
    nu = len(loops)
    for idx, lm in enumerate(models):
        nx, ny = lm.A.shape[0], lm.C.shape[0]
        n = nx + 3 * nu
        # hand-built on PIDLoop's own states: control.feedback(G, K).poles() gives ρ to 1e-15 but adds
        # ~1 ms per evaluation (×3–5 the whole analysis), and K needs append() (MIMO tf→ss needs slycot)
        M = np.zeros((n, n))
        M[:nx, :nx] = lm.A
        for j, (loop, p) in enumerate(zip(loops, pairing)):
            ii, di, yi = nx + 3 * j, nx + 3 * j + 1, nx + 3 * j + 2
            c = lm.C[p]
            # D' = ad·D − bd·(c·x − y_old);  u = −kp·c·x + I + D'
            dprime = np.zeros(n)
            dprime[:nx] = -loop.bd * c
            dprime[di] = loop.ad
            dprime[yi] = loop.bd
            u_row = dprime.copy()
            u_row[:nx] -= loop.kp * c
            u_row[ii] += 1.0
            M[:nx] += np.outer(lm.B[:, j], u_row)
            M[ii, ii] = 1.0
            M[ii, :nx] = -loop.bi * c
            M[di] = dprime
            M[yi, :nx] = c
        rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(M)))))
        G = responses[idx] if responses is not None else plant_frequency_response(lm)
        # numpy on the precomputed G: what control.singular_values_response of an FRD S computes (same Ms
        # bit for bit, measured), without ~1–1.5 ms of FRD algebra per evaluation
        Cm = np.zeros((len(z), nu, ny), dtype=complex)
        for j, (loop, p) in enumerate(zip(loops, pairing)):
            Cm[:, j, p] = loop.linear_feedback(z)
        S = np.linalg.inv(np.eye(ny)[None] + G @ Cm)
        ms = max(ms, float(np.max(np.linalg.svd(S, compute_uv=False))))
    return rho, ms


def loop_transfer_function(loop: PIDLoop) -> Any:
    """``C(z)`` of the unsaturated loop (:meth:`PIDLoop.linear_feedback`) as a python-control
    ``TransferFunction`` with the loop's sample time (a PI has no derivative term)."""
    z = control.tf([1.0, 0.0], [1.0], loop.dt)
    c = loop.kp + loop.bi / (z - 1.0)
    return c + loop.bd * (z - 1.0) / (z - loop.ad) if loop.bd else c


def loop_margins(lm: "LinearModel", loops: Sequence[PIDLoop], pairing: Sequence[int]) -> list[dict[str, float]]:
    """Classical margins of each loop alone (the other loops open) on the linear model ``lm``:
    ``control.stability_margins`` of ``L_j(z) = G_{pairing[j], j}(z)·C_j(z)``.

    ``gain_margin`` (factor), ``phase_margin_deg`` [°], ``w_phase_crossover`` and
    ``w_gain_crossover`` [rad per plant time unit]; ``inf``/``nan`` when there is no crossover.
    Frequencies below ``OMEGA_DT[0]/dt`` are not searched (the integrator's pole at z = 1)."""
    sys = lm.to_lti()
    out = []
    for j, (loop, p) in enumerate(zip(loops, pairing)):
        L = sys[p, j] * loop_transfer_function(loop)
        gm, pm, _, wpc, wgc, _ = control.stability_margins(L, epsw=OMEGA_DT[0] / lm.dt)
        # python-control's discrete search stops short of z = −1 (ω = π/dt), where the phase of a
        # PI on a lag plant reaches −180°: that crossover is added here
        l_nyquist = complex(np.squeeze(L(-1.0)))
        if l_nyquist.real < 0.0 and abs(math.log(abs(l_nyquist))) < abs(math.log(gm)):
            gm, wpc = 1.0 / abs(l_nyquist), math.pi / lm.dt
        out.append({"gain_margin": float(gm), "phase_margin_deg": float(pm),
                    "w_phase_crossover": float(wpc), "w_gain_crossover": float(wgc)})
    return out


# --- tuning scenario and simulation ----------------------------------------------------------

def tuning_episodes(case: Any, config: PIDConfig) -> list["TrainingEpisode"]:
    """The tuning scenario: ``config.tuning_episodes`` draws of ``case.sample_training_episode``
    from ``numpy.random.default_rng(config.tuning_seed)`` (random setpoint, random initial state
    and, for the heating coil, a fresh disturbance walk), each ``config.tuning_steps`` long
    (default: the case's training episode length)."""
    rng = np.random.default_rng(config.tuning_seed)
    steps = config.tuning_steps if config.tuning_steps is not None else int(case.episode_steps)
    return [case.sample_training_episode(rng, steps) for _ in range(config.tuning_episodes)]


def simulate_episodes(plant: "Plant", episodes: Sequence["TrainingEpisode"], law: DecentralisedPID,
                      record: bool = False) -> tuple[float, float, list[np.ndarray]]:
    """Closed loop of ``law`` on the nominal ``plant`` over the tuning episodes, the same way the
    bench runs it (measure, act, step with ``d[t]`` and ``d[t+1]``).  Returns the total IAE
    (Σ|e|·dt over episodes, outputs), the total input variation Σ|Δu| (including the first move
    from the bumpless-start input) and, if ``record``, the output trajectories."""
    dt = plant.dt
    iae_total, tv_total = 0.0, 0.0
    traces: list[np.ndarray] = []
    for ep in episodes:
        x = np.array(ep.x0, dtype=float)
        r = ep.setpoint.tolist()
        d = ep.d
        y = plant.output(x).tolist()
        law.start(y, d[0] if d.shape[1] else None)
        u_prev = [loop.i for loop in law.loops]
        ys: list[list[float]] = []
        for t in range(d.shape[0] - 1):
            u = law.update(r, y)
            iae_total += sum(abs(a - b) for a, b in zip(r, y)) * dt
            tv_total += sum(abs(a - b) for a, b in zip(u, u_prev))
            u_prev = u
            if record:
                ys.append(y)
            x = plant.step(x, np.array(u), d[t], d[t + 1])
            y = plant.output(x).tolist()
        if record:
            traces.append(np.array(ys))
    return iae_total, tv_total, traces


def build_law(gains: Sequence[LoopGains], pairing: Sequence[int], plant: "Plant", static: StaticModel,
              config: PIDConfig) -> DecentralisedPID:
    """The decentralised law for given gains (input ``j`` bounded to its own bounds)."""
    loops = [PIDLoop(g, plant.dt, plant.u_min[j], plant.u_max[j], filter_n=config.filter_n,
                     setpoint_weight=config.setpoint_weight, tracking_ratio=config.tracking_ratio)
             for j, g in enumerate(gains)]
    return DecentralisedPID(loops, pairing, static)


# --- the tuning ------------------------------------------------------------------------------

@dataclass(frozen=True)
class TunedGains:
    """Result of :func:`tune_pid`: the gains and everything needed to reproduce and audit them."""

    loops: tuple[LoopGains, ...]
    pairing: tuple[int, ...]
    simc: tuple[LoopGains, ...]
    simc_models: tuple[SIMCModel, ...]
    detune: float
    rga: tuple[tuple[float, ...], ...]
    operating_point: dict[str, list[float]]
    ms: float
    rho: float
    cost_start: float
    cost_final: float
    n_evals: int
    tuning_s: float
    method: str
    scenario: dict[str, Any] = field(default_factory=dict)
    names: dict[str, list[str]] = field(default_factory=dict)
    #: per loop, :func:`loop_margins` of the tuned gains on the design linearisation
    margins: tuple[dict[str, float], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (what ``prepare`` returns and the run configuration keeps)."""
        ins, outs = self.names.get("inputs", []), self.names.get("outputs", [])

        def per_loop(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
            return [{"input": ins[j] if j < len(ins) else j, "output": outs[p] if p < len(outs) else p,
                     **row} for j, (row, p) in enumerate(zip(rows, self.pairing))]

        return {
            "loops": per_loop([g.as_dict() for g in self.loops]),
            "simc_start": per_loop([g.as_dict() for g in self.simc]), "loop_margins": per_loop(self.margins),
            "simc_models": [m.as_dict() for m in self.simc_models], "detune": self.detune,
            "pairing": list(self.pairing), "rga": [list(r) for r in self.rga],
            "operating_point": self.operating_point, "ms": self.ms, "closed_loop_spectral_radius": self.rho,
            "cost_start": self.cost_start, "cost_final": self.cost_final, "n_evals": self.n_evals,
            "tuning_s": self.tuning_s, "method": self.method, "scenario": self.scenario,
        }


def _gains_from(z: np.ndarray, start: Sequence[LoopGains], derivative: bool) -> list[LoopGains]:
    """Gains from the optimisation variables: logs of the ratios to the start gains."""
    per = 3 if derivative else 2
    out = []
    for j, g in enumerate(start):
        zj = z[per * j: per * (j + 1)]
        out.append(LoopGains(kp=g.kp * math.exp(zj[0]), ti=g.ti * math.exp(zj[1]),
                             td=g.td * math.exp(zj[2]) if derivative else 0.0))
    return out


def robustness_models(plant: "Plant", lm: "LinearModel", episodes: Sequence[Any]) -> tuple[list, list[np.ndarray]]:
    """The linear models of the robustness check and their frequency responses: the design
    linearisation ``lm`` and every tuning episode's operating point (its setpoint at its mean
    disturbance), duplicates (linear plants) dropped; one :func:`plant_frequency_response` per
    model, so a search reuses them."""
    models = [lm]
    for ep in episodes:
        d_mean = ep.d.mean(axis=0) if plant.nd else None
        xe, ue = steady_state_for_output(plant, ep.setpoint, d_mean)
        lme = plant.linearize(xe, ue, d_mean)
        if not any(np.allclose(lme.A, m.A) and np.allclose(lme.B, m.B) and np.allclose(lme.C, m.C) for m in models):
            models.append(lme)
    return models, [plant_frequency_response(m) for m in models]


def tune_pid(case: Any, config: PIDConfig | None = None) -> TunedGains:
    """Design and tune the ``pid`` controller for ``case`` (procedure: :mod:`controllers.pid`).

    Deterministic: the same case (nominal plant and training sampler) and configuration give
    identical gains.  Reads only ``case.plant``, ``case.eps``, ``case.episode_steps`` and
    ``case.sample_training_episode``."""
    config = PIDConfig() if config is None else config
    t_start = time.perf_counter()
    plant = case.plant
    if plant.nu != plant.ny:
        raise ValueError(f"decentralised PID needs as many inputs as outputs, plant {plant.name!r} has "
                         f"{plant.nu} inputs and {plant.ny} outputs")
    episodes = tuning_episodes(case, config)
    setpoints = np.array([ep.setpoint for ep in episodes])

    # 1. design operating point and linearisation: median tuning setpoint, nominal disturbances
    y_design = np.median(setpoints, axis=0)
    x_op, u_op = steady_state_for_output(plant, y_design, plant.d_nominal if plant.nd else None)
    lm = plant.linearize(x_op, u_op, plant.d_nominal if plant.nd else None)
    static = static_model(plant, lm)

    models, responses = robustness_models(plant, lm, episodes)

    # 2. pairing by RGA of the steady-state gain
    lam = rga(static.G0)
    pairing = choose_pairing(static.G0)

    # 3. SIMC starting gains per loop, on the paired channel of the design linearisation
    derivative_flags = []
    simc_models = []
    for j, p in enumerate(pairing):
        m2 = simc_model(lm, p, j, second_order=True)
        use_d = {"on": True, "off": False}.get(config.derivative, m2.tau2 > m2.theta)
        m = m2 if use_d else simc_model(lm, p, j, second_order=False)
        if use_d and m.tau2 <= 0.0:  # forced derivative on a first-order model: start with Td = θ
            m = SIMCModel(k=m.k, tau1=m.tau1, tau2=m.theta, theta=m.theta, notes=m.notes + ("Td start = theta",))
        derivative_flags.append(use_d)
        simc_models.append(m)
    derivative = any(derivative_flags)

    def analyse(gains: Sequence[LoopGains]) -> tuple[float, float, DecentralisedPID]:
        law = build_law(gains, pairing, plant, static, config)
        rho, ms = loop_analysis(models, law.loops, pairing, responses)
        return rho, ms, law

    # 4. SIMC detuning: the smallest common tau_c/theta ratio >= tau_c_factor for which the
    #    unsaturated closed loop is stable with Ms <= ms_max (bisection in log scale)
    def simc_at(ratio: float) -> list[LoopGains]:
        out = []
        for m, f in zip(simc_models, derivative_flags):
            g = simc_gains(m, ratio * m.theta)
            out.append(g if f else LoopGains(g.kp, g.ti, 0.0))
        return out

    def feasible(ratio: float) -> bool:
        rho, ms, _ = analyse(simc_at(ratio))
        return rho < 1.0 and ms <= config.ms_max

    detune = config.tau_c_factor
    if not feasible(detune):
        lo_r, hi_r = detune, detune
        for _ in range(30):  # expand until feasible (large tau_c: slow, integral-light loops)
            lo_r, hi_r = hi_r, 2.0 * hi_r
            if feasible(hi_r):
                break
        else:
            raise RuntimeError(f"pid: no SIMC tau_c gives a stable loop with Ms <= {config.ms_max} "
                               f"for case {case.name!r}")
        for _ in range(20):
            mid = math.sqrt(lo_r * hi_r)
            lo_r, hi_r = (lo_r, mid) if feasible(mid) else (mid, hi_r)
        detune = hi_r
    start = simc_at(detune)

    # 5. cost on the tuning scenario: IAE per unit setpoint step [samples] + effort term
    step_total = float(np.sum([np.abs(ep.setpoint - plant.output(ep.x0)) for ep in episodes]))
    tv_min = 0.0
    for ep in episodes:
        d0, d1 = (ep.d[0], ep.d[-1]) if plant.nd else (None, None)
        u0 = np.clip(static.steady_input(plant.output(ep.x0), d0), plant.u_min, plant.u_max)
        u1 = np.clip(static.steady_input(ep.setpoint, d1), plant.u_min, plant.u_max)
        tv_min += float(np.sum(np.abs(u1 - u0)))
    step_total = max(step_total, 1e-12)
    tv_min = max(tv_min, 1e-12)
    n_evals = 0

    def raw_cost(gains: Sequence[LoopGains]) -> tuple[float, float, float]:
        rho, ms, law = analyse(gains)
        if not rho < 1.0:
            return UNSTABLE_COST * (1.0 + rho), rho, ms
        iae_total, tv_total, _ = simulate_episodes(plant, episodes, law)
        return iae_total / (step_total * plant.dt) + config.effort_weight * tv_total / tv_min, rho, ms

    cost_start, _, _ = raw_cost(start)

    def objective(z: np.ndarray) -> float:
        nonlocal n_evals
        n_evals += 1
        try:
            gains = _gains_from(z, start, derivative)
        except ValueError:
            return UNSTABLE_COST * 2.0
        c, rho, ms = raw_cost(gains)
        if ms > config.ms_max:  # exterior penalty, scaled by the starting cost
            c += config.ms_penalty * cost_start * (ms - config.ms_max)
        return c

    per = 3 if derivative else 2
    nz = per * len(start)
    z_best = np.zeros(nz)
    cost_final = cost_start
    if config.tune and config.max_evals > 0:
        simplex = np.vstack([np.zeros(nz), np.eye(nz) * config.simplex_step])
        res = scipy.optimize.minimize(objective, np.zeros(nz), method="Nelder-Mead", options={
            "initial_simplex": simplex, "maxfev": config.max_evals, "xatol": config.xatol,
            "fatol": config.fatol * cost_start})
        if res.fun < cost_start:
            z_best, cost_final = np.asarray(res.x, dtype=float), float(res.fun)
    loops = _gains_from(z_best, start, derivative)
    rho, ms, law = analyse(loops)
    margins = loop_margins(lm, law.loops, pairing)

    method = ("SIMC (Skogestad 2003) on the nominal linear model, tau_c = {:.3g}·theta (the least >= "
              "tau_c_factor with Ms <= {:g}), then Nelder-Mead on log-gains minimising IAE/step + {:g}·TV/TV_min over {} "
              "training-episode draws (seed {})").format(
        detune, config.ms_max, config.effort_weight, len(episodes), config.tuning_seed)
    if not config.tune:
        method = method.split(", then")[0] + " (no numerical optimisation)"
    scenario = {
        "seed": config.tuning_seed, "episodes": len(episodes), "steps": int(episodes[0].d.shape[0] - 1),
        "setpoints": setpoints.tolist(), "x0": [np.asarray(ep.x0).tolist() for ep in episodes],
        "operating_points_checked": len(models),
    }
    return TunedGains(
        loops=tuple(loops), pairing=tuple(pairing), simc=tuple(start), simc_models=tuple(simc_models),
        detune=detune, rga=tuple(tuple(float(v) for v in row) for row in lam),
        operating_point={"x": x_op.tolist(), "u": u_op.tolist(), "d": lm.d_op.tolist(), "y": static.y_op.tolist()},
        ms=ms, rho=rho, cost_start=float(cost_start), cost_final=float(cost_final), n_evals=n_evals,
        tuning_s=time.perf_counter() - t_start, method=method, scenario=scenario,
        names={"inputs": list(plant.input_names), "outputs": list(plant.output_names)}, margins=tuple(margins),
    )
