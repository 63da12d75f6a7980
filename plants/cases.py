"""The four cases of SPEC §2: a plant plus a fixed evaluation scenario and a training sampler.

The evaluation scenario (initial state, setpoint schedule, disturbance trajectory, plant-change
events, length) is fixed by the case and its seed and is never used for training or tuning;
:meth:`Case.sample_training_episode` draws training/tuning episodes from the case's ranges
instead (paper §4, §8.1).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from .base import Plant
from .disturbances import reflected_random_walk
from .distillation import Distillation
from .heating_coil import HeatingCoil
from .paper_machine import PaperMachine
from .registry import register_case

__all__ = ["Case", "Segment", "PlantChange", "TrainingEpisode"]


@dataclass(frozen=True)
class Segment:
    """Setpoint segment ``[start, stop)`` in steps, holding ``setpoint``."""

    start: int
    stop: int
    setpoint: np.ndarray


@dataclass(frozen=True)
class PlantChange:
    """At step ``t`` (from then on) the plant's gain is multiplied by ``gain_factor`` and then
    the parameters in ``params`` (if any) are set to the values given (``Plant.with_params``;
    absolute values, e.g. ``{"pole": 0.7}`` for the paper machine).  Without ``params`` it is
    the gain change of case 4 exactly (``PlantChange(3000, 2.0)``)."""

    t: int
    gain_factor: float = 1.0
    params: Mapping[str, float] | None = None

    def apply(self, plant: Plant) -> Plant:
        """``plant`` after this change."""
        plant = plant.scaled_gain(self.gain_factor)
        return plant.with_params(**self.params) if self.params else plant


@dataclass(frozen=True)
class TrainingEpisode:
    """One training/tuning episode: initial state, a constant setpoint and ``max_steps + 1``
    disturbance rows (empty columns for plants without disturbances)."""

    x0: np.ndarray
    setpoint: np.ndarray
    d: np.ndarray


@dataclass(frozen=True, repr=False)
class Case:
    """A plant and its evaluation scenario.

    Attributes (steps are plant sample times, ``plant.dt`` in ``plant.time_unit``):
      plant       nominal plant (what every controller is designed from)
      eps         tracking band per output (reward eq. 17, episode end, metrics)
      x0          initial state of the evaluation run
      segments    setpoint schedule
      d           disturbance trajectory, shape ``(n_steps + 1, nd)``
      events      plant changes during the run
      reward      the paper's reward for this case: ``"linear"`` (eq. 17) or ``"polar"`` (eq. 18)
      episode_steps, hold_steps   training episode length and the §8.1 early-end rule
      paper           ``(title, claim)``: the paper's section/figures for this case and what it reports
                      (the reproduction report's rows); None for cases the paper does not have
      pretrain_case   a case on the same nominal plant whose training episodes an online learner
                      may be pretrained on before the run (plant_change: ``siso``); None: none
      controller_options  per registered controller name, configuration the case declares for it
                      (e.g. ``{"lmpc": {"op_setpoint": (0.5,)}}``: where the MPC is designed);
                      ``controllers.make_controller`` applies them under the caller's own options
                      and the cell records the resulting configuration
    """

    name: str
    plant: Plant
    eps: np.ndarray
    x0: np.ndarray
    segments: tuple[Segment, ...]
    d: np.ndarray
    events: tuple[PlantChange, ...] = ()
    seed: int = 0
    reward: str = "linear"
    episode_steps: int = 200
    hold_steps: int = 5
    description: str = ""
    pretrain_case: str | None = None
    paper: tuple[str, str] | None = None
    controller_options: dict[str, dict[str, Any]] = field(default_factory=dict, compare=False)
    _sample_setpoint: Callable[[np.random.Generator], np.ndarray] | None = field(default=None, compare=False)
    _sample_x0: Callable[[np.random.Generator, np.ndarray], np.ndarray] | None = field(default=None, compare=False)

    @property
    def n_steps(self) -> int:
        return self.segments[-1].stop

    @property
    def dt(self) -> float:
        return self.plant.dt

    @property
    def setpoints(self) -> np.ndarray:
        """Setpoint per step, shape ``(n_steps, ny)``."""
        sp = np.empty((self.n_steps, self.plant.ny))
        for seg in self.segments:
            sp[seg.start:seg.stop] = seg.setpoint
        return sp

    def plant_at(self, t: int) -> Plant:
        """The true plant in force at step ``t`` (after any events with ``event.t <= t``)."""
        plant = self.plant
        for ev in self.events:
            if t >= ev.t:
                plant = ev.apply(plant)
        return plant

    def plants_by_step(self) -> list[tuple[int, Plant]]:
        """``[(first_step, plant), ...]`` — the plant changes once per event, so the runner
        does not rebuild plants every step."""
        out = [(0, self.plant)]
        for ev in sorted(self.events, key=lambda e: e.t):
            out.append((ev.t, self.plant_at(ev.t)))
        return out

    # --- training ---
    def sample_setpoint(self, rng: np.random.Generator) -> np.ndarray:
        assert self._sample_setpoint is not None
        return np.asarray(self._sample_setpoint(rng), dtype=float)

    def sample_training_episode(self, rng: np.random.Generator, steps: int | None = None) -> TrainingEpisode:
        """A training/tuning episode: random setpoint from the case's range (mimo: only feasible
        setpoints), randomised initial output, and (hvac) a fresh disturbance walk."""
        steps = self.episode_steps if steps is None else steps
        sp = self.sample_setpoint(rng)
        assert self._sample_x0 is not None
        x0 = np.asarray(self._sample_x0(rng, sp), dtype=float)
        d = training_disturbances(self.plant, steps, rng)
        return TrainingEpisode(x0=x0, setpoint=sp, d=d)

    def describe(self) -> dict:
        return {
            "name": self.name, "plant": self.plant.describe(), "eps": self.eps.tolist(), "seed": self.seed,
            "n_steps": self.n_steps, "x0": self.x0.tolist(), "reward": self.reward,
            "segments": [(s.start, s.stop, s.setpoint.tolist()) for s in self.segments],
            "events": [(e.t, e.gain_factor) if not e.params else (e.t, e.gain_factor, dict(e.params))
                       for e in self.events],
        }

    def __repr__(self) -> str:
        return f"Case({self.name!r}, plant={self.plant!r}, seed={self.seed}, n_steps={self.n_steps})"


def segments_from(setpoints: list[list[float]], length: int) -> tuple[Segment, ...]:
    return tuple(Segment(i * length, (i + 1) * length, np.array(sp, dtype=float)) for i, sp in enumerate(setpoints))


def disturbance_walk(plant: Plant, start: np.ndarray, n_steps: int, rng: np.random.Generator) -> np.ndarray:
    """The plant's measured-disturbance random walk (SPEC §1.3); empty columns if it has none."""
    if plant.nd == 0:
        return np.zeros((n_steps + 1, 0))
    return reflected_random_walk(start, plant.d_min, plant.d_max, plant.d_step_std, n_steps, rng)  # type: ignore[attr-defined]


def training_disturbances(plant: Plant, n_steps: int, rng: np.random.Generator) -> np.ndarray:
    """Training walks start anywhere in the disturbance range (not at the evaluation start)."""
    if plant.nd == 0:
        return np.zeros((n_steps + 1, 0))
    start = rng.uniform(plant.d_min, plant.d_max)  # type: ignore[attr-defined]
    return disturbance_walk(plant, start, n_steps, rng)


# --- the four cases ----------------------------------------------------------------------------

def _siso_setpoint(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.integers(0, 21) * 0.5])  # {0, 0.5, …, 10}


def _siso_x0(rng: np.random.Generator, sp: np.ndarray) -> np.ndarray:
    return np.array([rng.uniform(0.0, 10.0)])


def mimo_feasible_setpoint(plant: Distillation, rng: np.random.Generator, max_gap: float = 0.5,
                           y_max: float = 5.0) -> np.ndarray:
    """Rejection-sample ``y`` in ``[0, y_max]²`` with ``|y1 − y2| ≤ max_gap`` and ``K⁻¹y`` inside the
    input bounds (reachable at steady state)."""
    for _ in range(100_000):
        y1 = rng.uniform(0.0, y_max)
        y2 = rng.uniform(max(0.0, y1 - max_gap), min(y_max, y1 + max_gap))
        y = np.array([y1, y2])
        if plant.is_feasible(y):
            return y
    raise RuntimeError("no feasible distillation setpoint found")  # pragma: no cover


def _hvac_setpoint(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(30.0, 35.0)])


def _make_siso(seed: int) -> Case:
    plant = PaperMachine()
    return Case(
        name="siso", plant=plant, eps=np.array([0.1]), x0=np.array([0.0]),
        segments=segments_from([[2.0], [6.0], [4.0], [8.0]], 100), d=np.zeros((401, 0)), seed=seed,
        reward="linear", _sample_setpoint=_siso_setpoint, _sample_x0=_siso_x0,
        description="paper machine, moisture setpoint 2 → 6 → 4 → 8 %, 100 s each",
        paper=("Case 1, paper machine (Figs. 6–8)", "Learned with reward eq. 17; the learned policy tracks "
               "setpoint changes (output and input responses shown, no numbers given)."),
    )


def _make_mimo(seed: int) -> Case:
    plant = Distillation()
    return Case(
        name="mimo", plant=plant, eps=np.array([0.05, 0.05]), x0=np.array([0.0, 0.0]),
        segments=segments_from([[1.0, 1.0], [3.0, 2.5], [2.0, 2.0]], 200), d=np.zeros((601, 0)), seed=seed,
        reward="linear",
        _sample_setpoint=lambda rng: mimo_feasible_setpoint(plant, rng),
        _sample_x0=lambda rng, sp: mimo_feasible_setpoint(plant, rng),
        description="distillation column, [y_D, x_B] setpoint [1, 1] → [3, 2.5] → [2, 2], 200 min each",
        paper=("Case 2, distillation column (Fig. 10)", "Learned with reward eq. 17; tracks both compositions "
               "(responses shown, no numbers given)."),
    )


def _make_hvac(seed: int) -> Case:
    plant = HeatingCoil()
    n = 600
    rng = np.random.default_rng(seed)
    d = disturbance_walk(plant, plant.d_nominal, n, rng)
    x0 = plant.steady_state(np.array([200.0]), plant.d_nominal)

    def sample_x0(rng: np.random.Generator, sp: np.ndarray) -> np.ndarray:
        # steady state at a random valve position and random disturbances
        return plant.steady_state(np.array([rng.uniform(170.0, 300.0)]), rng.uniform(plant.d_min, plant.d_max))

    return Case(
        name="hvac", plant=plant, eps=np.array([0.1]), x0=x0,
        segments=segments_from([[30.0], [35.0], [32.0]], 200), d=d, seed=seed,
        reward="polar", _sample_setpoint=_hvac_setpoint, _sample_x0=sample_x0,
        description="heating coil, T_ao setpoint 30 → 35 → 32 °C, 200 s each, random-walk disturbances",
        paper=("Case 3, heating coil (Figs. 11–12)", "Eq. 17 gave an offset and did not learn; with the discrete "
               "polar reward eq. 18 the response is smooth and offset-free."),
    )


def _make_plant_change(seed: int) -> Case:
    plant = PaperMachine()
    return Case(
        name="plant_change", plant=plant, eps=np.array([0.1]), x0=np.array([0.0]),
        segments=segments_from([[2.0]], 6000), d=np.zeros((6001, 0)), seed=seed,
        events=(PlantChange(t=3000, gain_factor=2.0),), reward="linear", pretrain_case="siso",
        # training/tuning draws the siso ranges: the nominal plant is the same, and no controller
        # is designed on the evaluation setpoint (DDPG's online variant never uses this sampler)
        _sample_setpoint=_siso_setpoint, _sample_x0=_siso_x0,
        description="paper machine, setpoint 2 % for 6000 s; gain doubles (0.05 → 0.10) at t = 3000 s",
        paper=("Case 4, plant change (Figs. 13–14)", "Online learning at setpoint 2: learned by ≈ 2700 s; "
               "after the gain doubled, re-learned ≈ 1500 s after the change (the journal version: ≈ 1900 s and "
               "≈ 400 s)."),
    )


register_case("siso", _make_siso, env_id="ProcessControl/PaperMachine-v0")
register_case("mimo", _make_mimo, env_id="ProcessControl/Distillation-v0")
register_case("hvac", _make_hvac, env_id="ProcessControl/HeatingCoil-v0")
register_case("plant_change", _make_plant_change, env_id="ProcessControl/PaperMachineChange-v0")
