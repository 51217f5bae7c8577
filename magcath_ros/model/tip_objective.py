"""What the inverse drives to zero: the tip's error from a target, at equilibria
of the forward model, with its exact Jacobian in the currents.

The residual is the position error (m) and, with a target direction, the
weighted difference of the tip axis (the tip frame's z axis) and the target
direction, ``direction_weight`` (m/rad) times a near-angle (rad). Its
Jacobian comes from :meth:`DeflectionModel.tip_jacobian` (implicit
differentiation of the equilibrium), never from finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from magcath_ros.model.solver import DeflectionModel, Solution


@dataclass
class Point:
    """One iterate: currents (A), their equilibrium, the residual and its Jacobian.

    ``hops`` counts the forward solves chained from the start equilibrium to
    this one (0: the start itself, 1: solved directly from the start).
    ``cost`` is set by the iteration (the residual plus its regularisation).
    The Jacobian is computed on first use: a trial iterate that the iteration
    rejects (many, where the target is out of reach) never needs it.
    """

    currents: np.ndarray
    solution: Solution
    residual: np.ndarray  # (3,) m, or (6,) with a target direction
    position_error: float  # m
    direction_error: float | None  # rad
    hops: int
    objective: TipObjective = field(repr=False)
    cost: float = 0.0

    @property
    def stable(self) -> bool:
        return self.solution.stable

    @cached_property
    def jacobian(self) -> np.ndarray:
        """d(residual)/d(currents), (3 or 6, n_coils), m/A: exact, from implicit differentiation."""
        return self.objective.jacobian(self.solution)


def axis_angle(axis: np.ndarray, direction: np.ndarray) -> float:
    """The angle between two unit vectors, rad, accurate at 0 and pi."""
    return float(np.arctan2(np.linalg.norm(np.cross(axis, direction)), float(axis @ direction)))


class TipObjective:
    """The tip error of one target (``position``, m, and unit ``direction`` or
    ``None``, base frame) in one ``field`` (T), from the equilibrium ``start``
    (``None``: the catheter at rest, a cold inverse). Counts its forward solves.

    Trial iterates are solved with ``trial_model``: the same model with a
    smaller iteration budget, so that a trial step past a fold of the
    equilibria (where the catheter would snap, at the edge of the workspace)
    is rejected after a few iterations instead of being followed through the
    snap. Starts and verifications use ``model`` and its full budget."""

    def __init__(
        self,
        model: DeflectionModel,
        position: np.ndarray,
        direction: np.ndarray | None,
        field: np.ndarray,
        start: Solution | None,
        *,
        trial_model: DeflectionModel,
        direction_weight: float,
        tolerance: float,
        direction_tolerance: float,
    ) -> None:
        self.model, self.trial_model = model, trial_model
        self.position, self.direction, self.field, self.start = position, direction, field, start
        self.direction_weight = direction_weight
        self.tolerance, self.direction_tolerance = tolerance, direction_tolerance
        self.forward_solves = 0

    def point(self, currents: np.ndarray, solution: Solution, hops: int) -> Point:
        """The residual at ``solution`` (the equilibrium of ``currents``), its Jacobian on first use."""
        residual = solution.tip_position - self.position
        position_error = float(np.linalg.norm(residual))
        direction_error = None
        if self.direction is not None:
            axis = solution.tip_rotation[:, 2]
            residual = np.concatenate([residual, self.direction_weight * (axis - self.direction)])
            direction_error = axis_angle(axis, self.direction)
        return Point(currents.copy(), solution, residual, position_error, direction_error, hops, self)

    def jacobian(self, solution: Solution) -> np.ndarray:
        """The residual's exact Jacobian in the currents at ``solution`` (m/A)."""
        tip = self.model.tip_jacobian(solution)
        jacobian = tip[:3]
        if self.direction is not None:
            # d(axis) = omega x axis for a base-frame rotation omega.
            axis = solution.tip_rotation[:, 2]
            d_axis = -np.cross(axis, tip[3:], axisb=0, axisc=0)
            jacobian = np.vstack([jacobian, self.direction_weight * d_axis])
        return jacobian

    def evaluate(self, currents: np.ndarray, previous: Solution | None, hops: int, trial: bool = False) -> Point | None:
        """A forward solve warm-started from ``previous`` (cold without it), or ``None`` if it fails;
        with ``trial``, on the trial budget."""
        self.forward_solves += 1
        model = self.trial_model if trial else self.model
        solution = model.solve(currents, self.field, initial=previous)
        if not solution.converged:
            return None
        return self.point(currents, solution, hops)

    def reached(self, point: Point) -> bool:
        if point.position_error > self.tolerance:
            return False
        return point.direction_error is None or point.direction_error <= self.direction_tolerance

    def better(self, a: Point, b: Point) -> bool:
        """Whether point ``a`` is nearer the target than ``b`` (reached first, then the residual)."""
        ra, rb = self.reached(a), self.reached(b)
        if ra != rb:
            return ra
        return float(a.residual @ a.residual) < float(b.residual @ b.residual)
