"""The simulated scanner's catheter in motion: the as-built catheter's dynamics
(:class:`~magcath_ros.model.dynamics.CatheterDynamics`) integrated under the currents the
amplifiers deliver, on a fixed grid of steps. No ROS.

The state advances in steps of ``step`` (s) from the start, each under the amplifiers'
output at its end, so that the Jacobian kept by the integrator serves every step; a
time between two grid points sees the state of the last one at or before it. A step
that does not converge is first taken again in halves by the integrator
(:class:`~magcath_ros.model.dynamics.CatheterDynamics`, ``max_halvings``), landing on
the same grid point. One that fails even so (no convergence, or a residual that is not
finite) is counted, reported, and the catheter restarts at rest in the quasi-static
equilibrium of the currents at that instant: a shape it never reached is never returned
as good.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from magcath_ros.model import DeflectionModel
from magcath_ros.model.dynamics import CatheterDynamics, DynamicState


@dataclass(frozen=True)
class Shape:
    """The catheter as an image shows it: segment ends (N+1, 3) m, base frame; ``converged``
    False (with ``message``) when a step in the image's window failed. ``rotations``
    (N+1, 3, 3) R_base_node are the frames of a shape at one instant (the state's), ``None``
    for a mean over a window (a mean of frames is no frame)."""

    positions: np.ndarray
    converged: bool
    message: str = ""
    rotations: np.ndarray | None = None

    @property
    def tip(self) -> np.ndarray:
        return self.positions[-1]


class MovingCatheter:
    """``model``'s catheter moving in ``field`` (T) under ``currents_at(t)`` (A), from rest
    under zero currents at ``start`` (s); ``window`` (s) is the longest acquisition window
    asked of :meth:`shape`, ``sample_period`` (s) the spacing of :meth:`take_samples`."""

    def __init__(
        self,
        model: DeflectionModel,
        field: np.ndarray,
        currents_at: Callable[[float], np.ndarray],
        *,
        step: float,
        start: float = 0.0,
        window: float = 0.0,
        sample_period: float = 0.02,
    ) -> None:
        if not (np.isfinite(step) and step > 0.0):
            raise ValueError(f"dynamics_step must be > 0 s, got {step!r}")
        self.dynamics = CatheterDynamics(model)
        self.field = np.asarray(field, dtype=float)
        self.currents_at = currents_at
        self.step = float(step)
        self.start = float(start)
        self.failed_steps = 0
        self._sample_every = max(1, round(sample_period / self.step))
        state = self.dynamics.rest(currents_at(self.start), self.field)
        if not state.converged:
            raise ValueError(f"the as-built catheter does not solve at rest: {state.message}")
        self.dynamics.load_kernels(state, currents_at(self.start), self.field, self.step)
        self._index = 0  # grid index of self.state
        self.state = _at(state, self.start)
        keep = int(np.ceil(window / self.step)) + 2
        self._history: deque[tuple[int, DynamicState]] = deque([(0, self.state)], maxlen=keep)
        self._samples: deque[tuple[float, np.ndarray]] = deque([(self.start, self.state.tip.copy())], maxlen=10000)
        self._failures: deque[tuple[int, str]] = deque(maxlen=64)

    def time_of(self, index: int) -> float:
        return self.start + index * self.step

    def advance_to(self, t: float) -> DynamicState:
        """Integrate to the last grid point at or before ``t`` (s); that state."""
        last = int(np.floor((t - self.start) / self.step + 1e-9))
        if last <= self._index:
            return self.state
        times = [self.time_of(j) for j in range(self._index + 1, last + 1)]
        trajectory = self.dynamics.simulate(self.state, lambda t: self.currents_at(t), self.field, times[-1], self.step)
        for state in trajectory.states[1:]:
            self._index += 1
            if not state.converged:
                self._restart(state.message)
                if self._index < last:
                    return self.advance_to(t)
                break
            self._accept(state)
        return self.state

    def _accept(self, state: DynamicState) -> None:
        self.state = state
        self._history.append((self._index, state))
        if self._index % self._sample_every == 0:
            self._samples.append((self.time_of(self._index), state.tip.copy()))

    def _restart(self, why: str) -> None:
        """A failed step: count it, remember it, and go on from rest in the quasi-static equilibrium."""
        self.failed_steps += 1
        self._failures.append((self._index, why))
        t = self.time_of(self._index)
        rest = self.dynamics.rest(self.currents_at(t), self.field)
        if not rest.converged:  # stay where it was, at rest
            rest = self.dynamics.at_rest(self.state.q)
        self._accept(_at(rest, t))

    def shape(self, t: float, window: float = 0.0) -> Shape:
        """The catheter in an image taken at ``t`` (s): the state at the last grid point at or
        before ``t``, or with ``window`` > 0 the mean of the states on [t - window, t]."""
        self.advance_to(t)
        last = int(np.floor((t - self.start) / self.step + 1e-9))
        first = int(np.ceil((t - window - self.start) / self.step - 1e-9)) if window > 0.0 else last
        states = [s for j, s in self._history if first <= j <= last] or [self.state]
        failures = [why for j, why in self._failures if first <= j <= last]
        positions = np.mean([s.positions for s in states], axis=0)
        rotations = states[0].rotations if len(states) == 1 else None
        if failures:
            why = f"the catheter's dynamics failed in the image's window: {failures[-1]}"
            return Shape(positions, False, why, rotations)
        return Shape(positions, True, rotations=rotations)

    def take_samples(self) -> list[tuple[float, np.ndarray]]:
        """The tips (t in s, m) on the sample grid since the last call, oldest first."""
        out = list(self._samples)
        self._samples.clear()
        return out


def _at(state: DynamicState, t: float) -> DynamicState:
    """``state`` at time ``t`` (the rest state of :meth:`CatheterDynamics.rest` is at t = 0)."""
    return replace(state, t=float(t))
