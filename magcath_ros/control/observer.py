"""The motion observer: the model's own catheter, moved by the commands sent, to predict each image.

The quasi-static Smith predictor (:mod:`.history`) compares an image with the model's
*equilibrium* for the currents in force when it was taken. A catheter in water is not at
that equilibrium while it swings, and the difference would read as model error. The
observer runs the dynamic model (:class:`magcath_ros.model.dynamics.CatheterDynamics`,
the controller's catheter) in step with the controller: at every controller step it
integrates from the last one under the currents sent then (held between steps, as the
amplifiers follow them but for their lag of a few ms), and keeps the tip's trajectory for
``keep_for`` s. An image taken at ``stamp`` is then compared with the model's *moving*
tip at ``stamp`` (linear between the steps), so the swing the model predicts is no model
error; what remains is the error of the static shape plus the error of the predicted swing.

A step that does not converge resets the observer to the model's equilibrium for the
currents in force (the swing is then unknown until it has decayed) and is counted in
``failures``; until a trajectory covers an image, :meth:`tip_at` returns ``None`` and the
static prediction is used. No ROS; SI units.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Protocol

import numpy as np


class State(Protocol):
    """What the dynamic model's ``DynamicState`` offers here."""

    t: float
    tip: np.ndarray
    converged: bool
    message: str


class Dynamics(Protocol):
    """The dynamic model's stepping (:class:`magcath_ros.model.dynamics.CatheterDynamics`)."""

    def rest(self, currents: np.ndarray, field: np.ndarray) -> State: ...

    def step(self, state: State, currents: np.ndarray, field: np.ndarray, dt: float) -> State: ...


class MotionObserver:
    """The model's moving tip under the commands sent (module docstring)."""

    def __init__(self, dynamics: Dynamics, keep_for: float, max_step: float) -> None:
        self.dynamics = dynamics
        self.keep_for = float(keep_for)
        self.max_step = float(max_step)  # s: the longest integration step
        self.failures = 0
        self.message = ""
        self._field: np.ndarray | None = None
        self._state: State | None = None
        self._time = -math.inf  # s: the observer's clock (the last step's end)
        self._currents: np.ndarray | None = None  # A: in force from self._time on
        self._trace: deque[tuple[float, np.ndarray]] = deque()

    def set_field(self, field: np.ndarray, currents: np.ndarray) -> None:
        """A new field (T): the model restarts at rest under ``currents`` (A); the trajectory is forgotten."""
        self._field = np.array(field, dtype=float)
        self._restart(currents)

    def _restart(self, currents: np.ndarray) -> None:
        self._currents = np.array(currents, dtype=float)
        state = self.dynamics.rest(self._currents, self._field)
        self._state = state if state.converged else None
        self._trace.clear()
        if self._state is None:
            self.message = f"the model's equilibrium does not solve: {state.message}"

    def advance(self, t: float, currents: np.ndarray) -> None:
        """Integrate to ``t`` (s) under the currents in force, then hold ``currents`` (A) from ``t``."""
        if self._field is None:
            return
        if self._state is None:
            self._restart(currents)
            self._time = float(t)
            if self._state is not None:
                self._trace.append((self._time, self._state.tip.copy()))
            return
        if not math.isfinite(self._time):
            self._time = float(t)
            self._trace.append((self._time, self._state.tip.copy()))
        while t - self._time > 1e-9:
            h = min(self.max_step, t - self._time)
            state = self.dynamics.step(self._state, self._currents, self._field, h)
            if not state.converged:
                self.failures += 1
                self.message = f"a step of the model's motion failed ({state.message}): restarted at rest"
                self._restart(self._currents)
                self._time = float(t)
                break
            self._state = state
            self._time += h
            self._trace.append((self._time, state.tip.copy()))
        self._currents = np.array(currents, dtype=float)
        horizon = t - self.keep_for
        while len(self._trace) > 2 and self._trace[1][0] < horizon:
            self._trace.popleft()

    def tip_at(self, stamp: float) -> np.ndarray | None:
        """The model's moving tip (m) at ``stamp`` (s), linear between steps; ``None`` if not covered."""
        trace = self._trace
        if not trace or stamp < trace[0][0] or stamp > trace[-1][0] + 1e-9:
            return None
        times = [t for t, _ in trace]
        k = int(np.searchsorted(times, stamp))
        if k == 0:
            return trace[0][1].copy()
        if k >= len(trace):
            return trace[-1][1].copy()
        (t0, p0), (t1, p1) = trace[k - 1], trace[k]
        w = 0.0 if t1 <= t0 else (stamp - t0) / (t1 - t0)
        return p0 + w * (p1 - p0)
