"""The motion observer: the model's own catheter, moved by the commands sent, to predict each image.

The quasi-static Smith predictor (:mod:`.history`) compares an image with the model's
*equilibrium* for the currents in force when it was taken. A catheter in water is not at
that equilibrium while it swings, and the difference would read as model error. The
observer runs the dynamic model (:class:`magcath_ros.model.dynamics.CatheterDynamics`,
the controller's catheter) in step with the controller, on a fixed grid of steps of
``step`` s from the first call: at every controller step it integrates the grid steps that
have ended by then, each under the currents sent before it ended (held between the
controller's steps, as the amplifiers follow them but for their lag of a few ms), and keeps
the tip's trajectory for ``keep_for`` s. An image taken at ``stamp`` is then compared with
the model's *moving* tip at ``stamp`` (linear between the grid points), so the swing the
model predicts is no model error; what remains is the error of the static shape plus the
error of the predicted swing.

Why a fixed grid. The implicit integrator keeps its Jacobian from step to step only for one
step length (:meth:`~magcath_ros.model.dynamics.CatheterDynamics.step`). A node's timer
does not fire at exact intervals, and a late one would ask for a longer step: each step a
new length, each a fresh Jacobian (several times the cost of a step with the kept one), and
a long one converges worse. On the grid every step has the same length, so a controller
that falls behind catches up with cheap steps. A command then takes effect at the grid
point after it, not at its own instant: at most one ``step`` late (with the controller's
period as ``step``, as in :class:`~magcath_ros.control.feedback.FeedbackController`, not
late at all when its steps fall on the grid).

The model's currents follow the commands at most at ``max_rate`` (A/s, the controller's
``max_current_rate``; the whole change scaled, as its rate limit does). On time, the commands
already change within it, and the model takes them whole. A late controller step makes a
larger change at once (its rate limit credits the whole interval); the model then ramps to
it, as the commands would have, had the step been on time, instead of jumping, whose steps
need many Jacobian refreshes each and so delay the next controller step further.

:meth:`set_field` also loads the integrator's compiled kernels (one step, thrown away),
so that the first real step does not wait for them.

A step that does not converge resets the observer to the model's equilibrium for the
currents in force (the swing is then unknown until it has decayed), its grid restarting
there, and is counted in ``failures``; until a trajectory covers an image, :meth:`tip_at`
returns ``None`` and the static prediction is used. No ROS; SI units.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Protocol

import numpy as np


class State(Protocol):
    """What the dynamic model's ``DynamicState`` offers here."""

    t: float
    tip: np.ndarray
    q_dot: np.ndarray
    converged: bool
    message: str


class Dynamics(Protocol):
    """The dynamic model's stepping (:class:`magcath_ros.model.dynamics.CatheterDynamics`)."""

    def rest(self, currents: np.ndarray, field: np.ndarray) -> State: ...

    def simulate(self, state: State, currents: np.ndarray, field: np.ndarray, t_end: float, dt: float) -> Any:
        """Steps of ``dt`` to ``t_end`` (s) under constant currents: its ``states``, the start first."""

    def load_kernels(self, state: State, currents: np.ndarray, field: np.ndarray, dt: float) -> None: ...


class MotionObserver:
    """The model's moving tip under the commands sent (module docstring)."""

    def __init__(self, dynamics: Dynamics, keep_for: float, step: float, max_rate: float = math.inf) -> None:
        if not (math.isfinite(step) and step > 0.0):
            raise ValueError(f"the observer's step must be > 0 s, got {step!r}")
        if not max_rate > 0.0:
            raise ValueError(f"the observer's max_rate must be > 0 A/s, got {max_rate!r}")
        self.max_rate = float(max_rate)  # A/s: the fastest change of the model's currents (module docstring)
        self.dynamics = dynamics
        self.keep_for = float(keep_for)
        self.step = float(step)  # s: the grid's step (module docstring)
        self.failures = 0
        self.message = ""
        self._field: np.ndarray | None = None
        self._state: State | None = None
        self._start = -math.inf  # s: the grid's origin (the first call after a restart)
        self._index = 0  # the grid point of self._state
        self._currents: np.ndarray | None = None  # A: in force from the last call on
        self._applied: np.ndarray | None = None  # A: the model's catheter's, at the last grid point
        self._trace: deque[tuple[float, np.ndarray]] = deque()

    def set_field(self, field: np.ndarray, currents: np.ndarray) -> None:
        """A new field (T): the model restarts at rest under ``currents`` (A); the trajectory is
        forgotten; the integrator's kernels are loaded now."""
        self._field = np.array(field, dtype=float)
        self._restart(currents)
        if self._state is not None:
            self.dynamics.load_kernels(self._state, self._currents, self._field, self.step)

    def _restart(self, currents: np.ndarray) -> None:
        self._currents = np.array(currents, dtype=float)
        self._applied = self._currents.copy()
        state = self.dynamics.rest(self._currents, self._field)
        self._state = state if state.converged else None
        self._start, self._index = -math.inf, 0
        self._trace.clear()
        if self._state is None:
            self.message = f"the model's equilibrium does not solve: {state.message}"

    @property
    def angle_rates(self) -> np.ndarray | None:
        """The model's angle rates (N, 3) rad/s at its last grid point; ``None`` without a state."""
        return None if self._state is None else self._state.q_dot

    def _time_of(self, index: int) -> float:
        return self._start + index * self.step

    def advance(self, t: float, currents: np.ndarray) -> None:
        """Integrate the grid steps ended by ``t`` (s) under the currents in force, then hold
        ``currents`` (A) from ``t``."""
        if self._field is None:
            return
        if self._state is None:
            self._restart(currents)
        if self._state is None:
            return
        if not math.isfinite(self._start):
            self._start = float(t)
            self._trace.append((self._start, self._state.tip.copy()))
        last = math.floor((t - self._start) / self.step + 1e-9)
        if last > self._index:
            self._integrate(last - self._index, t)
        self._currents = np.array(currents, dtype=float)
        horizon = t - self.keep_for
        while len(self._trace) > 2 and self._trace[1][0] < horizon:
            self._trace.popleft()

    def _integrate(self, count: int, t: float) -> None:
        """``count`` grid steps under the currents in force, reached at ``max_rate`` from those
        the model's catheter was under (module docstring); a failed step restarts at rest from ``t``."""
        done = 0
        while done < count:
            applied, ramping = self._towards(self._currents)
            runs = 1 if ramping else count - done
            state = self._state
            trajectory = self.dynamics.simulate(state, applied, self._field, state.t + runs * self.step, self.step)
            self._applied = applied
            for new in trajectory.states[1:]:
                if not new.converged:
                    self.failures += 1
                    self.message = f"a step of the model's motion failed ({new.message}): restarted at rest"
                    self._restart(self._currents)
                    if self._state is not None:  # the grid starts again from now
                        self._start = float(t)
                        self._trace.append((self._start, self._state.tip.copy()))
                    return
                self._state = new
                self._index += 1
                self._trace.append((self._time_of(self._index), new.tip.copy()))
            done += runs

    def _towards(self, currents: np.ndarray) -> tuple[np.ndarray, bool]:
        """The currents (A) of the next grid step on the way to ``currents``, and whether they fall
        short of them: the whole change scaled down to at most ``max_rate`` per step, as the
        controller's rate limit moves them (a change within it, to rounding, is taken whole)."""
        change = currents - self._applied
        limit = self.max_rate * self.step
        largest = float(np.max(np.abs(change))) if len(change) else 0.0
        if largest <= limit * (1.0 + 1e-9):
            return currents.copy(), False
        return self._applied + change * (limit / largest), True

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
