"""The ``pid`` controller: the bench's verbs around the tuned decentralised law (procedure:
:mod:`controllers.pid`)."""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ..base import MEASUREMENT_LIMIT, Controller, Measurement, check_measurement
from .config import PIDConfig
from .law import DecentralisedPID, StaticModel
from .tuning import TunedGains, build_law, static_model, tune_pid

__all__ = ["PIDController"]


class PIDController(Controller):
    """Decentralised discrete PI/PID for any case (one loop per input, pairing by RGA).

    ``prepare()`` tunes once (:func:`controllers.pid.tuning.tune_pid`); ``reset()`` only re-arms
    the bumpless start of the next action.  ``act`` is the fast path: a few float operations per
    loop, finiteness of every measured value checked on plain floats (a NaN/inf anywhere, or a
    wrong shape, falls back to :func:`controllers.base.check_measurement`, which raises
    ``ValueError``)."""

    name = "pid"
    config_class = PIDConfig
    deterministic = True
    learns_online = False
    color = "tab:blue"

    def __init__(self, case: Any, config: PIDConfig | None = None) -> None:
        super().__init__(case, PIDConfig() if config is None else config)
        self.tuned: TunedGains | None = None
        self._law: DecentralisedPID | None = None
        self._started = False
        self._prepare_record: dict[str, Any] | None = None
        self._ny = self.plant.ny
        self._shape = (self._ny,)
        self._has_d = self.plant.nd > 0

    # --- design ---
    def prepare(self, progress: bool = False) -> dict[str, Any]:
        """Run the tuning procedure (:mod:`controllers.pid`) once; later calls return the same
        JSON-serialisable record (``tuning_s`` [s], ``gains``, ``method``, ``design``)."""
        if self._prepare_record is not None:
            return self._prepare_record
        t0 = time.perf_counter()
        self.tuned = tune_pid(self.case, self.config)
        self._law = build_law(self.tuned.loops, self.tuned.pairing, self.plant,
                              self._static(), self.config)
        self._started = False
        record = self.tuned.as_dict()
        self._prepare_record = {"tuning_s": time.perf_counter() - t0, "gains": record["loops"],
                                "method": record["method"], "design": record}
        if progress:
            print(f"pid[{self.case.name}]: tuned in {self._prepare_record['tuning_s']:.2f} s: {record['loops']}")
        return self._prepare_record

    def _static(self) -> StaticModel:
        """The bumpless-start map of the design linearisation (see :class:`StaticModel`)."""
        assert self.tuned is not None
        op = self.tuned.operating_point
        d = np.asarray(op["d"], dtype=float) if self.plant.nd else None
        lm = self.plant.linearize(np.asarray(op["x"]), np.asarray(op["u"]), d)
        return static_model(self.plant, lm)

    def _prepared_law(self) -> DecentralisedPID:
        if self._law is None:
            raise RuntimeError("PIDController.prepare() must run before reset()/act()")
        return self._law

    # --- closed loop ---
    def reset(self) -> None:
        """Clear run state only: the loop states are initialised at the next (first) action.
        ``RuntimeError`` if :meth:`prepare` has not run."""
        self._prepared_law()
        self._started = False

    def act(self, m: Measurement) -> np.ndarray:
        """Bounded action, shape (nu,), in the plant's input units."""
        if not self._started:
            return self._first_act(m)
        try:
            y, r = m.y, m.y_sp
            if y.shape != self._shape or r.shape != self._shape:
                check_measurement(m, self._ny)
            ys, rs = y.tolist(), r.tolist()
            s = sum(map(abs, ys + rs + m.x.tolist()))   # NaN stays NaN (max() would drop it)
            if self._has_d:
                s += sum(map(abs, m.d.tolist()))
        except AttributeError:  # not numpy arrays: the slow, general check
            check_measurement(m, self._ny)
            ys, rs = np.asarray(m.y, dtype=float).tolist(), np.asarray(m.y_sp, dtype=float).tolist()
            s = 0.0
        if not s <= MEASUREMENT_LIMIT:  # a NaN/inf or an absurd value somewhere: the full check raises
            check_measurement(m, self._ny)
        return np.array(self._law.update(rs, ys))  # type: ignore[union-attr]

    def _first_act(self, m: Measurement) -> np.ndarray:
        law = self._prepared_law()
        check_measurement(m, self._ny, self.plant.nd)
        ys = np.asarray(m.y, dtype=float).tolist()
        rs = np.asarray(m.y_sp, dtype=float).tolist()
        law.start(ys, np.asarray(m.d, dtype=float) if self._has_d else None)
        self._started = True
        return np.array(law.update(rs, ys))

    def gain_schedule(self, max_factor: float = 2.0, ms_max: float = 2.0) -> Any:
        """A :class:`controllers.pid.schedule.GainSchedule` on this (prepared) controller's loops:
        multipliers on its gains within a verified stable range (what an agent that tunes the PID
        acts on)."""
        from .schedule import GainSchedule
        return GainSchedule(self, max_factor, ms_max)

    def stats(self) -> dict[str, float]:
        """``saturated_steps``: loop-samples where the PID output was clipped to a bound."""
        return {"saturated_steps": float(self._law.saturated) if self._law is not None else 0.0}

    def describe(self) -> dict[str, Any]:
        """Configuration and, once prepared, the tuned design (``gains``, ``design``)."""
        out = super().describe()
        if self._prepare_record is not None:
            out["gains"] = self._prepare_record["gains"]
            out["design"] = self._prepare_record["design"]
        return out

    def __repr__(self) -> str:
        return f"PIDController({self.config!r})"
