"""Following the loads: from an equilibrium under one load case to the equilibrium
under another, along the path that changing the loads slowly would take; compiled.

"Given the coil currents, the simultaneous numerical solution of deflection
model equations (20) [...] together with the mechanical equilibrium equations
(3-12)" (Section III-B) has more than one solution for large loads (the
catheter bends up to about 4.5 rad, and the coil torques depend on the shape).
:func:`follow` picks the one a real catheter reaches: load continuation from
the start, each step a Newton run (:func:`newton.newton`) accepted only if it
converges cleanly to a stable equilibrium, and where the path folds (the
catheter would snap), pseudo-transient relaxation (:func:`newton.relax`) along
the catheter's own motion.

A load path is the straight line from (currents c0, field b0, dead-load scale
s0) at lam = 0 to (c1, b1, s1) at lam = 1. From rest, c0 = 0, b0 = b1 and
s0 = 0: the dead loads (weights, tip loads) ramp up with the currents, so that
lam = 0 is the unloaded catheter, in equilibrium at its rest angles.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from magcath_ros.model import blocksolve, newton
from magcath_ros.model.equilibrium import LoadCase, Rod, evaluate, new_balance, new_frames
from magcath_ros.model.jacobian import jacobian_blocks, new_blocks
from magcath_ros.model.newton import Factored, Settings
from magcath_ros.model.state import Factorisation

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
# How a path ended: on its end, out of iterations, or at a fold it could not pass.
REACHED, BUDGET_EXHAUSTED, FOLD = 0, 1, 2

NO_FACTORISATION = Factored(np.empty((0, 5, 3, 3)), np.empty((0, 3, 3, 3)), 0)


class Ends(NamedTuple):
    """A load path's ends at lam = 0 and 1, each the currents (A) followed by the field (T)
    and the dead-load scale."""

    start: np.ndarray
    end: np.ndarray


class Budget(NamedTuple):
    """What following a path may spend and must meet: Newton ``iterations``, the final
    relative tolerance ``rtol``, and ``stable_sign``, the sign of det J of the unloaded
    catheter, which a stable equilibrium shares."""

    iterations: int
    rtol: float
    stable_sign: int


@njit(cache=True)
def _at(lam: float, ends: Ends) -> LoadCase:
    """The loads at ``lam``, and the end itself at lam = 1: ``start + lam (end - start)``
    rounds there (from 3 T to 1e-34 T it gave a zero field, whose straight shape was
    returned as the 1e-34 T solution)."""
    start, end = ends
    loads = end.copy() if lam >= 1.0 else start + lam * (end - start)
    n_coils = len(loads) - 4
    return LoadCase(loads[:n_coils], loads[n_coils : n_coils + 3], loads[n_coils + 3])


@njit(cache=True)
def factorisation_sign(run: newton.Run, given_sign: int, rod: Rod, loads: LoadCase) -> int:
    """The sign of det J that belongs to a run: the given factorisation's, if it used
    that one, else :func:`run_sign`."""
    if run.factor_from == newton.GIVEN:
        return given_sign
    return run_sign(run, rod, loads)


@njit(cache=True)
def run_sign(run: newton.Run, rod: Rod, loads: LoadCase) -> int:
    """The sign of det J at a run given no factorisation: its own factorisation's, or, when
    it factorised none (converged at once), that of a fresh Jacobian at its angles."""
    if run.factor_from == newton.OWN:
        return run.sign
    n = len(run.theta)
    blocks, factor = new_blocks(n), blocksolve.new_factor(n)
    jacobian_blocks(run.theta, rod, loads, run.frames, run.balance, blocks)
    return blocksolve.factorize(blocks, factor)


@njit(cache=True)
def first_step(rod: Rod, loads: LoadCase) -> tuple[float, Factored]:
    """The first load step of a cold solve, from the linear response; and the factorised
    Jacobian at rest, which serves the first chord step.

    At the unloaded catheter the solve is linear: the Newton step is the
    small-deflection beam solution. Its tip turn (the sum of the segment angles)
    says how nonlinear the full load is; the first step is sized to turn the tip
    by about ``FIRST_TURN`` rad, so a large load is not first tried whole and failed.
    """
    n = len(rod.rest_angles)
    frames, state = new_frames(n), new_balance(n)
    evaluate(rod.rest_angles, rod, loads, frames, state)
    blocks, factor = new_blocks(n), blocksolve.new_factor(n)
    jacobian_blocks(rod.rest_angles, rod, loads, frames, state, blocks)
    at_rest = Factored(blocks, factor, blocksolve.factorize(blocks, factor))
    linear = np.empty((n, 3))
    blocksolve.solve(blocks, factor, at_rest.sign, state.residual, linear)
    turn = np.sqrt(np.sum(linear.sum(axis=0) ** 2))
    if not np.isfinite(turn) or turn <= FIRST_TURN:
        return 1.0, at_rest
    return FIRST_TURN / turn, at_rest


# follow and from_rest are inlined into the entry points of tuples below, their only callers:
# numba optimises every compiled function again with all it calls linked in, so each
# function of its own costs `magcath compile` another optimisation of the whole Newton
# iteration.
@njit(cache=True, inline="always")
def follow(
    theta0: np.ndarray, rod: Rod, ends: Ends, budget: Budget, given: Factored, use_given: bool, first: float
) -> tuple[newton.Run, int, int, float, int, bool]:
    """Follow the loads from lam = 0 (where ``theta0`` is in equilibrium) to 1.

    Each step is accepted only if Newton converges cleanly (steps that contract
    without damping) to a stable equilibrium (det J keeps the unloaded
    catheter's sign, ``budget.stable_sign``), which keeps the path on one
    branch; the step halves on failure and grows on success. The first attempt
    is ``first`` of the way; the given factorisation (of ``theta0``) serves it.
    Where the path folds or bifurcates (the catheter would snap) or the budget
    runs out, it relaxes from the last equilibrium on the path, at full load.

    Returns (the last run, Newton iterations, accepted steps, the load fraction
    reached, how it ended: ``REACHED``/``BUDGET_EXHAUSTED``/``FOLD``, whether
    the sign of det J at the last run is the stable one).
    """
    lam, step, used, steps = 0.0, first, 0, 0
    theta = theta0.copy()
    previous, previous_lam = theta0.copy(), -1.0  # for the secant predictor, once a step is accepted
    guess = np.empty_like(theta0)
    while True:
        target = min(1.0, lam + step)
        if previous_lam < 0.0:
            guess[:, :] = theta
        else:
            guess[:, :] = theta + (theta - previous) * ((target - lam) / (lam - previous_lam))
        loads = _at(target, ends)
        rtol = budget.rtol if target >= 1.0 else max(budget.rtol, PATH_RTOL)
        settings = Settings(min(STEP_ITERATIONS, budget.iterations - used), rtol, True)
        run = newton.newton(guess, rod, loads, settings, given, use_given)
        used += run.iterations
        stable = run.converged and factorisation_sign(run, given.sign, rod, loads) == budget.stable_sign
        use_given = False  # the secant predictor beats a chord step from the last Jacobian
        if stable:
            steps += 1
            if target >= 1.0:
                return run, used, steps, 1.0, REACHED, True
            previous[:, :] = theta
            previous_lam = lam
            theta[:, :] = run.theta
            lam = target
            if run.iterations <= STEP_ITERATIONS // 2:
                step = min(1.0, 2.0 * step)
            continue
        step *= 0.5
        if used >= budget.iterations or step < SMALLEST_STEP:
            break
    loads = _at(1.0, ends)
    final = newton.relax(theta, rod, loads, max(1, budget.iterations - used), budget.rtol)
    used += final.iterations
    stable = run_sign(final, rod, loads) == budget.stable_sign
    if final.converged:
        return final, used, steps, lam, REACHED, stable
    return final, used, steps, lam, BUDGET_EXHAUSTED if used >= budget.iterations else FOLD, stable


@njit(cache=True, inline="always")
def from_rest(rod: Rod, loads: LoadCase, budget: Budget) -> tuple[newton.Run, int, int, float, int, bool]:
    """Continuation from the unloaded catheter to ``loads`` (currents, A, in a field, T, at
    dead-load scale 1): the currents and the dead loads ramp up together from zero, the
    field stays; see :func:`follow`."""
    n_coils = len(loads.currents)
    start, end = np.zeros(n_coils + 4), np.empty(n_coils + 4)
    end[:n_coils] = loads.currents
    end[n_coils : n_coils + 3] = loads.field
    end[n_coils + 3] = 1.0
    start[n_coils : n_coils + 3] = loads.field
    first, at_rest = first_step(rod, LoadCase(loads.currents, loads.field, 1.0))
    # The rest factorisation serves the first step when it is regular (always, for a
    # rod with positive stiffness). A computed flag, not the literal True: numba would
    # compile ``follow`` once more for a literal argument.
    regular = at_rest.sign != 0
    return follow(rod.rest_angles, rod, Ends(start, end), budget, at_rest, regular, first)


# The entry points for Python: the same kernels, each bundle passed as a plain tuple of its
# fields. Numba types a NamedTuple argument from Python through its slow path, several
# times slower than a plain tuple, which a warm solve would feel (bench/before_after.py).


@njit(cache=True)
def from_rest_of_tuples(rod: tuple, loads: tuple, budget: tuple) -> tuple[newton.Run, int, int, float, int, bool]:
    """:func:`from_rest` on ``Rod(*rod)``, ``LoadCase(*loads)``, ``Budget(*budget)``."""
    return from_rest(Rod(*rod), LoadCase(*loads), Budget(*budget))


@njit(cache=True)
def follow_of_tuples(
    theta0: np.ndarray, rod: tuple, ends: tuple, budget: tuple, given: tuple, use_given: bool, first: float
) -> tuple[newton.Run, int, int, float, int, bool]:
    """:func:`follow` on ``Rod(*rod)``, ``Ends(*ends)``, ``Budget(*budget)``, ``Factored(*given)``."""
    return follow(theta0, Rod(*rod), Ends(*ends), Budget(*budget), Factored(*given), use_given, first)


@dataclass(frozen=True)
class Outcome:
    """A compiled run (:class:`newton.Run`), the factorisation it ended with (reused by
    warm starts), and whether its equilibrium is stable (det J has the unloaded sign)."""

    run: newton.Run
    factorisation: Factorisation | None
    stable: bool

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
    """Load continuation on one discretised rod, from rest or from an equilibrium.

    ``rtol`` is the residual tolerance relative to the largest load or elastic
    moment; ``stable_sign`` the sign of det J of the unloaded catheter, which
    a stable equilibrium shares.
    """

    def __init__(self, rod: Rod, rtol: float, stable_sign: int) -> None:
        self.rod = rod
        self.rtol = rtol
        self.stable_sign = stable_sign
        self._rod_fields = tuple(rod)  # for the entry points of tuples

    def from_rest(self, currents: np.ndarray, field: np.ndarray, budget: int) -> tuple[Outcome, int, int, str]:
        """Continuation from the unloaded catheter to ``currents`` (A) in ``field`` (T):
        (outcome, Newton iterations, accepted steps, message: empty when it converged)."""
        result = from_rest_of_tuples(self._rod_fields, (currents, field, 1.0), (budget, self.rtol, self.stable_sign))
        return self._outcome(result, None)

    def from_equilibrium(
        self,
        theta0: np.ndarray,
        currents0: np.ndarray,
        field0: np.ndarray,
        given: Factorisation | None,
        currents: np.ndarray,
        field: np.ndarray,
        budget: int,
    ) -> tuple[Outcome, int, int, str]:
        """Continuation from the equilibrium ``theta0`` under ``currents0`` in ``field0``
        (``given``: its factorised Jacobian, if kept) to ``currents`` in ``field``."""
        ends = (np.concatenate([currents0, field0, [1.0]]), np.concatenate([currents, field, [1.0]]))
        factored = (given.blocks, given.factor, given.sign) if given else tuple(NO_FACTORISATION)
        budget_ = (budget, self.rtol, self.stable_sign)
        result = follow_of_tuples(theta0, self._rod_fields, ends, budget_, factored, given is not None, 1.0)
        return self._outcome(result, given)

    def relax(self, theta: np.ndarray, currents: np.ndarray, field: np.ndarray, budget: int) -> Outcome:
        """Relaxation (:func:`newton.relax`) from ``theta`` under ``currents`` in ``field``."""
        loads = LoadCase(currents, field, 1.0)
        run = newton.relax(theta, self.rod, loads, budget, self.rtol)
        stable = run_sign(run, self.rod, loads) == self.stable_sign
        return Outcome(run, self._factorisation(run, None), stable)

    def _outcome(self, result: tuple, given: Factorisation | None) -> tuple[Outcome, int, int, str]:
        run, iterations, steps, lam, ended, stable = result
        outcome = Outcome(run, self._factorisation(run, given), bool(stable))
        if ended == REACHED:
            return outcome, int(iterations), int(steps), ""
        why = (
            "iteration budget exhausted" if ended == BUDGET_EXHAUSTED else "no convergence past a fold of the load path"
        )
        message = f"{why}: reached load fraction {lam:.4g}; residual {run.residual_norm:.3g} N m"
        return outcome, int(iterations), int(steps), message

    @staticmethod
    def _factorisation(run: newton.Run, given: Factorisation | None) -> Factorisation | None:
        if run.factor_from == newton.OWN:
            return Factorisation(run.blocks, run.factor, int(run.sign))
        return given if run.factor_from == newton.GIVEN else None
