"""The desired command: the currents (and the model's equilibrium) the loop heads for.

For a new target (or field) the full inverse, from the desired currents so that it stays
on the catheter's branch (cold before any command and after a recovery). For each new
model-error estimate a correction (:mod:`.corrector`) from the desired equilibrium,
pulled towards the currents of the target's full inverse with the weight
``reference_weight``. The pull is for the weak directions of the Jacobian: near the edge of
its reach the tip moves one or two orders of magnitude less per ampere in the weakest
direction than in the strongest, so a correction of a few tenths of a millimetre there (as
much as the tracking noise moves the estimate) takes tens of milliamperes, and the model's
error for such moves is large (``M = F G^+ - I``, :mod:`.feedback`, is far from normal
there: a move in a weak direction shows up in a strong one). The pull leaves part of a
correction in those directions undone instead; whether the aim is within reach is judged
without it: the same steps without the pull, not commanded. When the residual stays above
``correction_tolerance`` without the pull for ``OUT_OF_REACH_STALLS`` corrections in a row,
the aim is out of reach and the command is the closest tip found (with the pull); if a
current is at its limit then, the full inverse (global: other currents, its seeds) first
looks, once per target, for currents that reach it. A target with a tip direction is
always solved by the full inverse (the corrections follow the position only).

The planner owns its :class:`~magcath_ros.model.InverseSolver`: the solver's warm state
follows the desired command (a correction moves it). No ROS; SI units.
"""

from __future__ import annotations

import math

import numpy as np

from magcath_ros.control.corrector import Corrector
from magcath_ros.model import InverseResult, InverseSolver, Solution

#: Corrections in a row that end short of the aim before the aim counts as out of reach.
OUT_OF_REACH_STALLS = 3


class CommandPlanner:
    """The desired currents for an aim (module docstring): ``desired``, ``solution``, ``status``."""

    def __init__(
        self,
        inverse: InverseSolver,
        *,
        reference_weight: float,
        correction_damping: float,
        correction_steps: int,
        correction_tolerance: float,
    ) -> None:
        self.inverse = inverse
        self.max_currents = np.asarray(inverse.model.max_currents, dtype=float)
        self.corrector = Corrector(inverse.model, correction_damping, correction_steps, inverse.tolerance)
        self.reference_weight = float(reference_weight)
        self.correction_tolerance = float(correction_tolerance)
        self.desired = np.zeros(len(self.max_currents))  # A
        self.solution: Solution | None = None  # the model's equilibrium for ``desired``, once known
        self.result: InverseResult | None = None  # the last full inverse's
        self.status = ""  # reached, approaching, closest (out of reach) or the inverse's
        self.failure = ""  # why the last full inverse failed ("": it did not)
        self.aim_error = math.inf  # m: how far the model's tip for the desired command is from the aim
        self._reference: np.ndarray | None = None  # A: the last full inverse's currents (the pull's)
        self._stalls = 0  # corrections in a row that ended short of the aim
        self._searched = False  # whether the full inverse has looked for other currents for this target

    @property
    def out_of_reach(self) -> bool:
        return self.status == "closest"

    def new_target(self) -> None:
        """The full inverse may search once more for other currents."""
        self._searched = False

    def use_inverse(self, inverse: InverseSolver, field: np.ndarray | None) -> None:
        """Plan on ``inverse`` (another model of the same catheter: an online calibration's) from now
        on, from the same desired currents: their equilibrium in the new model, solved warm from the
        old one in ``field`` (T), is its warm state (cold when there is no field or it does not solve)."""
        solution = None
        if field is not None:
            solution = inverse.model.solve(self.desired, field, initial=self.solution, enforce_limits=False)
            solution = solution if solution.converged else None
        old = self.corrector
        self.inverse = inverse
        self.corrector = Corrector(inverse.model, old.damping, old.steps, old.tolerance)
        self.solution = solution
        inverse.last_solution = solution
        if field is not None:
            inverse.prepare(field)

    def rest(self) -> None:
        """Head for zero currents; the next full inverse is cold (the load path from rest)."""
        self.desired = np.zeros_like(self.desired)
        self.solution = None
        self.inverse.reset()

    def forget_result(self) -> None:
        """The next full inverse starts from no command (after a recovery: cold, from rest)."""
        self.result = None

    def solve(self, aim: np.ndarray, field: np.ndarray, direction: np.ndarray | None) -> None:
        """The full inverse for ``aim`` (m), from the desired currents (cold before any command)."""
        initial = self.desired if self.result is not None else None
        try:
            result = self.inverse.solve(aim, field, direction, initial=initial)
        except ValueError as exc:  # a corrected target behind the clamp: the estimate is wrong
            self.failure = f"the corrected target {np.round(aim * 1e3, 2).tolist()} mm is invalid: {exc}"
            return
        self.result = result
        if result.status == "failed":
            self.failure = f"the inverse failed: {result.reason}; the last command stays"
            return
        self.failure = ""
        self.status = result.status
        self._stalls = 0
        self.aim_error = result.position_error
        self.desired = result.current_vector
        self.solution = result.solution
        self._reference = result.current_vector.copy()  # what the corrections are pulled towards

    def correct(self, aim: np.ndarray, field: np.ndarray, direction: np.ndarray | None, ramping: bool) -> None:
        """Follow a new aim (m) with a correction from the desired equilibrium (module docstring);
        ``ramping`` while the command has not reached the desired currents yet."""
        solution = self.solution
        if solution is None or direction is not None:
            self.solve(aim, field, direction)
            return
        error = float(np.linalg.norm(aim - solution.tip_position))
        solution, error = self.corrector.descend(solution, aim, error, field, self.reference_weight, self._reference)
        self.aim_error = error
        self.desired = solution.currents.copy()
        self.solution = solution
        self.inverse.last_solution = solution  # the solver's warm state follows the desired command
        if error <= self.correction_tolerance:
            self._stalls, self.status = 0, "reached"
            return
        if ramping:
            self.status = "approaching"
            return
        if self.reference_weight > 0.0:
            unpulled = self.corrector.descend(solution, aim, error, field, 0.0, self._reference)[1]
            if unpulled <= self.correction_tolerance:
                # Within reach, and short of it only by the pull: in a weak direction of the Jacobian,
                # where reaching the aim would move the currents far from the inverse's.
                self._stalls, self.status = 0, "approaching"
                return
        # Short of the aim. Once that persists with a current at its limit the local steps are
        # stuck there: the full inverse looks, once per target, for other currents.
        self._stalls += 1
        at_limit = bool(np.any(np.abs(self.desired) >= self.max_currents * (1.0 - 1e-6)))
        if self._stalls >= OUT_OF_REACH_STALLS and at_limit and not self._searched:
            self._searched = True  # once per target: each search may move the currents far
            self.solve(aim, field, direction)
            self._stalls = OUT_OF_REACH_STALLS if self.status == "closest" else 0
        else:
            self.status = "closest" if self._stalls >= OUT_OF_REACH_STALLS else "approaching"
