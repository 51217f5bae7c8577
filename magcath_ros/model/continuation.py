"""Following the loads: from an equilibrium under one load case to the equilibrium
under another, along the path that changing the loads slowly would take.

"Given the coil currents, the simultaneous numerical solution of deflection
model equations (20) [...] together with the mechanical equilibrium equations
(3-12)" (Section III-B) has more than one solution for large loads (the
catheter bends up to about 4.5 rad, and the coil torques depend on the shape).
:class:`LoadPath` picks the one a real catheter reaches: load continuation
from the start, each step a compiled Newton run (:func:`newton.newton`)
accepted only if it converges cleanly to a stable equilibrium, and where the
path folds (the catheter would snap), pseudo-transient relaxation
(:func:`newton.relax`) along the catheter's own motion.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from magcath_ros.model import newton
from magcath_ros.model.equilibrium import Rod
from magcath_ros.model.state import Equilibrium, Factorisation, LoadCase

# Points on the continuation path short of the full load need only stay on
# the branch, not meet the final tolerance.
PATH_RTOL = 1e-6
# Tip turn (rad) of the linear response that the first load step of a cold
# solve aims at. At 1 rad the first step of a very soft catheter (1 mm tube,
# 4 MPa, 5 cm, a tip coil across the field) converged, by rounding-level luck,
# onto another stable branch than the ramp follows (the stress suite's rotated
# copy of it did not); 0.7 rad costs about 4 % more iterations on the prototype.
FIRST_TURN = 0.7
# Newton iterations allowed for one continuation step before it is halved.
STEP_ITERATIONS = 10
# The smallest continuation step, as a fraction of the load change.
SMALLEST_STEP = 1e-4

_NO_BLOCKS = np.empty((0, 5, 3, 3))
_NO_FACTOR = np.empty((0, 3, 3, 3))


@dataclass(frozen=True)
class Outcome:
    """One compiled run (:class:`newton.Run`) and the factorisation it ended with."""

    run: newton.Run
    factorisation: Factorisation | None

    @property
    def converged(self) -> bool:
        return bool(self.run.converged)

    @property
    def iterations(self) -> int:
        return int(self.run.iterations)

    @property
    def theta(self) -> np.ndarray:
        return self.run.theta


class LoadPath:
    """Newton runs, relaxation and load continuation on one discretised rod.

    ``rtol`` is the residual tolerance relative to the largest load or elastic
    moment; ``stable_sign`` the sign of det J of the unloaded catheter, which
    a stable equilibrium shares.
    """

    def __init__(self, rod: Rod, rtol: float, stable_sign: int) -> None:
        self.rod = rod
        self.rtol = rtol
        self.stable_sign = stable_sign

    def newton(
        self,
        theta: np.ndarray,
        loads: LoadCase,
        max_iterations: int,
        strict: bool,
        given: Factorisation | None,
        rtol: float,
    ) -> Outcome:
        blocks, factor, sign = (given.blocks, given.factor, given.sign) if given else (_NO_BLOCKS, _NO_FACTOR, 0)
        run = newton.newton(
            theta, self.rod, loads.currents, loads.field, loads.scale, max_iterations, strict, rtol,
            blocks, factor, sign, given is not None,
        )  # fmt: skip
        return Outcome(run, self._factorisation(run, given))

    def relax(self, theta: np.ndarray, loads: LoadCase, max_iterations: int) -> Outcome:
        run = newton.relax(theta, self.rod, loads.currents, loads.field, loads.scale, max_iterations, self.rtol)
        return Outcome(run, self._factorisation(run, None))

    @staticmethod
    def _factorisation(run: newton.Run, given: Factorisation | None) -> Factorisation | None:
        if run.factor_from == newton.OWN:
            return Factorisation(run.blocks, run.factor, int(run.sign))
        return given if run.factor_from == newton.GIVEN else None

    def is_stable(self, outcome: Outcome, loads: LoadCase) -> bool:
        """Whether det(J) at the outcome has the unloaded catheter's sign."""
        factorisation = outcome.factorisation
        if factorisation is None:
            factorisation = Equilibrium(self.rod, outcome.theta, loads).jacobian().factor()
        return factorisation.sign == self.stable_sign

    def first_step(self, loads: LoadCase) -> tuple[float, Factorisation]:
        """The first load step of a cold solve, from the linear response.

        At the unloaded catheter the solve is linear: the Newton step is the
        small-deflection beam solution. Its tip turn (the sum of the segment
        angles) says how nonlinear the full load is; the first step is sized to
        turn the tip by about ``FIRST_TURN`` rad, so a large load is not first
        tried whole and failed. The factorised Jacobian serves the first chord step.
        """
        state = Equilibrium(self.rod, self.rod.rest_angles, loads)
        factorisation = state.jacobian().factor()
        linear = factorisation.solve(-state.residual.reshape(-1)).reshape(-1, 3)
        turn = float(np.linalg.norm(linear.sum(axis=0)))
        if not np.isfinite(turn) or turn <= FIRST_TURN:
            return 1.0, factorisation
        return FIRST_TURN / turn, factorisation

    def follow(
        self,
        theta0: np.ndarray,
        loads_at: Callable[[float], LoadCase],
        budget: int,
        given: Factorisation | None,
        first_step: float = 1.0,
    ) -> tuple[Outcome, int, int, str]:
        """Follow the loads from lam = 0 (where ``theta0`` is in equilibrium) to 1.

        Each step is accepted only if Newton converges cleanly (steps that
        contract without damping) to a stable equilibrium (det J keeps its
        sign), which keeps the path on one branch; the step halves on failure
        and grows on success. The first attempt is the whole way, or
        ``first_step``; ``given`` (a factorisation at ``theta0``) serves that
        first attempt. Returns (last outcome, iterations, steps, message).
        """
        lam, step, used, steps = 0.0, first_step, 0, 0
        theta, previous = theta0, None  # previous: (lam, theta) for the secant predictor
        while True:
            target = min(1.0, lam + step)
            guess = theta
            if previous is not None:
                guess = theta + (theta - previous[1]) * (target - lam) / (lam - previous[0])
            rtol = self.rtol if target >= 1.0 else max(self.rtol, PATH_RTOL)
            loads = loads_at(target)
            attempt = self.newton(guess, loads, min(STEP_ITERATIONS, budget - used), True, given, rtol)
            used += attempt.iterations
            given = None  # the secant predictor beats a chord step from the last Jacobian
            if attempt.converged and self.is_stable(attempt, loads):
                steps += 1
                if target >= 1.0:
                    return attempt, used, steps, ""
                previous, theta, lam = (lam, theta), attempt.theta, target
                if attempt.iterations <= STEP_ITERATIONS // 2:
                    step = min(1.0, 2.0 * step)
                continue
            step *= 0.5
            if used >= budget or step < SMALLEST_STEP:
                break
        # The path folds or bifurcates (the catheter would snap) or the budget ran
        # out: relax from the last equilibrium on the path, at full load.
        final = self.relax(theta, loads_at(1.0), max(1, budget - used))
        used += final.iterations
        if final.converged:
            return final, used, steps, ""
        why = "iteration budget exhausted" if used >= budget else "no convergence past a fold of the load path"
        message = f"{why}: reached load fraction {lam:.4g}; residual {final.run.residual_norm:.3g} N m"
        return final, used, steps, message

    def from_rest(self, currents: np.ndarray, field: np.ndarray, budget: int) -> tuple[Outcome, int, int, str]:
        """Continuation from the unloaded catheter to ``currents`` (A) in ``field`` (T).

        The dead loads (weights, tip loads) ramp up with the currents, so that
        lam = 0 is the unloaded catheter, in equilibrium at its rest angles.
        """

        def loads_at(lam: float) -> LoadCase:
            return LoadCase(lam * currents, field, lam)

        first_step, factorisation = self.first_step(loads_at(1.0))
        rest = self.rod.rest_angles.copy()
        return self.follow(rest, loads_at, budget, factorisation, first_step)

    def from_equilibrium(
        self,
        theta0: np.ndarray,
        start: LoadCase,
        given: Factorisation | None,
        currents: np.ndarray,
        field: np.ndarray,
        budget: int,
    ) -> tuple[Outcome, int, int, str]:
        """Continuation from the equilibrium ``theta0`` under ``start`` to ``currents`` in ``field``."""
        c0, b0 = start.currents, start.field

        def loads_at(lam: float) -> LoadCase:
            return LoadCase(c0 + lam * (currents - c0), b0 + lam * (field - b0), 1.0)

        return self.follow(theta0, loads_at, budget, given)
