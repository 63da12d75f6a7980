"""Offset-free disturbance estimation shared by ``lmpc`` and ``nmpc`` (one implementation).

Every state of the plants here is measured (siso/mimo: the state is the output; hvac: ``T_wo`` and
``T_ao``, SPEC §1.3), so the estimator needs no state observer, only a disturbance model.  Both MPCs
predict with an additive state disturbance ``ŵ`` (state units per step), held constant over the
horizon::

    x[k+1] = F(x[k], u[k], d) + ŵ

``ŵ`` is a filter, with unit steady-state gain, of the one-step prediction error of the model::

    e[t] = x[t] − F(x[t−1], u[t−1], d[t−1], d[t])
    D[t] = Φ D[t−1] + e[t],      ŵ[t] = (I − Φ) D[t]                                  (estimator)

- ``Φ = A`` (default, ``MPCConfig.estimator = "plant"``), the model's own dynamics: then ``D`` is
  exactly ``x − x_model`` with ``x_model`` the model run in open loop on the applied inputs, i.e.
  the classical output-disturbance estimate of DMC/IMC (``d̂ = y − ŷ``, here on every measured
  state) written as a state disturbance ``ŵ = (I − A) d̂`` (for the linear model identically; for
  nmpc ``A`` is the linearisation, an approximation of the same filter).  It has no tuning
  parameter and reacts to a model error at the plant's own speed — on the slow distillation column
  (a = e^(−1/75)) a faster filter turns one step's gain error into a 75× larger steady-state offset
  estimate.
- ``Φ = (1 − α)·I`` (``estimator = "first_order"``, ``estimator_gain = α``): ``ŵ`` follows ``e``
  with a first-order lag; α = 1 is the plain last prediction error.  This is the steady-state
  Kalman filter of the augmented model ``x+ = F + w, w+ = w`` in the limit of noise-free state
  measurements.

Offset-free property (Muske & Badgwell 2002; Pannocchia & Rawlings 2003): at a closed-loop steady
state ``e`` is constant, so ``ŵ = e`` and the model plus ŵ reproduces the plant's steady state; the
target ``(x_s, u_s)`` computed with ŵ (:class:`controllers.mpc.target.SteadyStateTarget`) then puts
the true output on the setpoint — whatever the model error (the doubled gain of ``plant_change``,
the linearisation error on hvac).

The disturbance reading ``d[t]`` is known when ``x[t]`` arrives, so the one-step prediction uses it
as ``d_next`` (the heating coil's term in the change of ``T_ai``); the MPC's predictions over the
horizon hold ``d`` constant.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["DisturbanceEstimator"]

#: one-step prediction model ``F(x, u, d, d_next) -> x_next`` (numpy)
Predictor = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class DisturbanceEstimator:
    """The filtered one-step prediction error ŵ of the module docstring.

    ``update(x, d)`` takes the state measured now and the disturbance reading now and returns ŵ
    (state units per step); ``record(u)`` stores the input applied now for the next prediction.
    ``Phi`` is the filter matrix Φ (nx × nx) with spectral radius < 1."""

    def __init__(self, predict: Predictor, Phi: np.ndarray) -> None:
        Phi = np.asarray(Phi, dtype=float)
        if Phi.ndim != 2 or Phi.shape[0] != Phi.shape[1] or np.max(np.abs(np.linalg.eigvals(Phi))) >= 1.0:
            raise ValueError(f"estimator filter Φ must be a square matrix with spectral radius < 1, got {Phi.tolist()}")
        self.predict = predict
        self.nx = Phi.shape[0]
        self.Phi = Phi
        self.I_Phi = np.eye(self.nx) - Phi
        self.reset()

    @classmethod
    def first_order(cls, predict: Predictor, nx: int, alpha: float) -> "DisturbanceEstimator":
        """Φ = (1 − α)·I."""
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"estimator gain α must lie in (0, 1], got {alpha!r}")
        return cls(predict, (1.0 - alpha) * np.eye(nx))

    def reset(self) -> None:
        self.w = np.zeros(self.nx)
        self.D = np.zeros(self.nx)
        self._x: np.ndarray | None = None
        self._u: np.ndarray | None = None
        self._d: np.ndarray | None = None

    def update(self, x: np.ndarray, d: np.ndarray) -> np.ndarray:
        u = self._u
        if u is not None and self._x is not None:
            # ``M.dot(v)`` is ``M @ v`` (the same BLAS call, the same bits) with less call overhead
            D = self.Phi.dot(self.D) + (x - self.predict(self._x, u, self._d, d))
            self.D = D
            self.w = self.I_Phi.dot(D)                                    # (estimator)
        self._x, self._d = x, d
        self._u = None
        return self.w

    def record(self, u: np.ndarray) -> None:
        self._u = u
