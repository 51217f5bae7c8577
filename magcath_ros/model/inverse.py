"""The inverse: coil currents that put the catheter's tip on a target.

Liu et al. (IEEE/ASME Trans. Mechatronics 22(4), 2017) invert the Jacobian from
coil currents to tip position iteratively with damped least squares (DLS). We do
the same, as a bounded damped least squares iteration on the tip residual in a
trust region of current space:

* the Jacobian d(tip)/d(currents) is exact, from implicit differentiation of the
  converged equilibrium (:meth:`DeflectionModel.tip_jacobian`), never from
  finite differences;
* every forward solve of an iterate is warm-started from the previous iterate's
  equilibrium, and the solver keeps the last solution (its *warm state*), so
  that a target that moves a little is solved in a few forward solves;
* each step solves the bounded linear least-squares problem

      min_d  |J d + r|^2 + mu^2 |i + d - i_ref|^2 + lambda^2 |d|^2
      s.t.   -i_max <= i + d <= i_max,   |d|_inf <= Delta

  (``scipy.optimize.lsq_linear``, bounded-variable least squares), so the
  currents never leave their limits. ``lambda`` is the DLS damping (a small
  multiple of |J|), ``Delta`` a trust radius (A) grown and shrunk by the gain
  ratio of actual to predicted decrease: near the straight catheter only the
  axial coils act linearly, and an undamped step in the side coils would
  overshoot far. ``mu`` is a small regularisation towards the reference
  currents ``i_ref`` (zero, or ``initial`` when given): the catheter has six
  coils and the tip three (or five, with a direction) degrees of freedom, and
  in the null space of J this term alone acts, so that among the currents
  that reach the target the iteration prefers the ones nearest the reference
  (small norm without ``initial``). Its bias on the tip is of order
  mu^2 |i - i_ref| / sigma_min(J); when the iteration stalls outside the
  tolerance, ``mu`` is cut (down to zero).

The iteration stops as soon as the tip is within the tolerance.

What "the tip these currents give" means. The catheter has several stable
equilibria for the same currents (hysteresis), so a forward solve needs a
starting equilibrium. The reported tip is that of the model's own semantics,
``model.solve(currents, field, initial=start)``, where ``start`` is the
equilibrium the inverse started from: its warm state (the last solution, which
is what a model node commanded with the last currents holds), or ``None`` for a
cold inverse (the ramp from zero currents). This is what the model node computes
when it is commanded from its current state. When the iterates went from
``start`` to the result in one forward solve, that solve is the verification;
otherwise the currents are solved once more from ``start``, and if that lands
on another equilibrium than the iterates' (a jump across a fold), the iteration
continues from the verified equilibrium. Unstable equilibria (the sign of det of
the equilibrium Jacobian changed, :attr:`Solution.stable`) are never accepted.

The tip residual is the position error (m) and, with a target direction, the
weighted difference of the tip axis (the tip frame's z axis) and the target
direction, ``direction_weight`` (m/rad) times a near-angle (rad).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from magcath_ros.model.so3 import hat
from magcath_ros.model.solver import CurrentsLike, DeflectionModel, Solution, finite_vector3

# The regularisation weights tried, m/A: each stage cuts mu when the iteration stalls.
# A solve stops as out of reach when the tip error fell by less than this
# fraction in the last _STALL_ITERATIONS iterations.
_STALL_ITERATIONS = 8
_STALL_GAIN = 0.01
_MU_STAGES = (1e-4, 1e-6, 0.0)


@dataclass(frozen=True)
class InverseResult:
    """The outcome of one inverse solve (SI units, base frame).

    ``currents`` maps each coil name to amperes, all within the coils' limits.
    ``tip_position`` (m) and ``tip_rotation`` (R_base_tip) are those of the
    verification forward solve of exactly these currents (``solution``):
    ``model.solve(currents, field, initial=start)`` with ``start`` the
    solver's warm state when the solve began (``None`` for a cold solve), see
    the module docstring. ``position_error`` is the distance from that tip to
    the target (m); ``direction_error`` the angle between the tip axis and the
    target direction (rad), ``None`` without a target direction. ``status``:
    ``"reached"`` (within the tolerances), ``"closest"`` (out of reach: the
    nearest reachable tip found), ``"failed"`` (the forward model did not
    converge; ``reason`` says where). A failed result carries the start's
    currents and tip (zero currents and the unloaded catheter's tip for a
    cold solve), never NaN and never currents beyond the limits, and ``solution``
    is ``None``.
    """

    currents: dict[str, float]
    tip_position: np.ndarray
    tip_rotation: np.ndarray
    position_error: float
    direction_error: float | None
    status: str
    reason: str
    iterations: int
    forward_solves: int
    solve_time: float
    solution: Solution | None = None

    @property
    def current_vector(self) -> np.ndarray:
        """The currents (A) in the model's coil order."""
        return np.array(list(self.currents.values()))

    @property
    def tip_axis(self) -> np.ndarray:
        return self.tip_rotation[:, 2]

    def to_dict(self) -> dict:
        """A JSON-ready summary (lists of floats, SI units as its ``units`` entry says).

        ``stable`` is whether the equilibrium of the returned currents is stable
        (``None`` for a failed solve, which has none)."""
        return {
            "status": self.status,
            "reason": self.reason,
            "stable": self.solution.stable if self.solution is not None else None,
            "currents": dict(self.currents),
            "tip_position": self.tip_position.tolist(),
            "tip_axis": self.tip_axis.tolist(),
            "tip_rotation": self.tip_rotation.tolist(),
            "position_error": self.position_error,
            "direction_error": self.direction_error,
            "iterations": self.iterations,
            "forward_solves": self.forward_solves,
            "solve_time": self.solve_time,
            "units": {
                "currents": "A",
                "tip_position": "m, base frame",
                "tip_axis": "unit vector, base frame",
                "tip_rotation": "rotation matrix R_base_tip (columns: tip axes in the base frame)",
                "position_error": "m",
                "direction_error": "rad",
                "solve_time": "s",
            },
        }


@dataclass
class _Point:
    """One iterate: currents, their equilibrium, residual, Jacobian and cost.

    ``hops`` counts the forward solves chained from the start equilibrium to
    this one (0: the start itself, 1: solved directly from the start).
    """

    currents: np.ndarray
    solution: Solution
    residual: np.ndarray
    jacobian: np.ndarray
    position_error: float
    direction_error: float | None
    hops: int
    cost: float = 0.0

    @property
    def stable(self) -> bool:
        return self.solution.stable


@dataclass
class _Run:
    """What one solve works towards, where it started, and its forward solve count."""

    target: np.ndarray
    direction: np.ndarray | None
    field: np.ndarray
    start: Solution | None
    forward_solves: int = 0


class InverseSolver:
    """Damped least squares inverse kinematics (Liu et al. 2017) on a :class:`DeflectionModel`.

    ``tolerance`` (m, default 1e-5 = 0.01 mm) is the tip position error at which
    a target counts as reached; ``direction_tolerance`` (rad, default 1e-3) the
    same for the tip axis when a target direction is given; ``direction_weight``
    (m/rad, default 0.01: 1 rad of axis error costs as much as 10 mm of
    position error) weighs the direction against the position.
    ``max_iterations`` bounds the damped least squares steps of one solve;
    ``current_tolerance`` (A) is the step below which the iteration counts as
    stationary (scaled by 1e-2); ``damping`` is lambda relative to |J|;
    ``initial_radius`` and ``max_step`` (A) the first and the largest trust
    radius (the largest change of any one current in one step);
    ``branch_restarts`` bounds how often the iteration continues from the
    verified equilibrium after landing on another one.

    Starts. A cold solve near the straight catheter starts badly: there only
    the axial coils move the tip to first order. So the solver keeps ``seeds``
    cold forward solutions (currents from a scrambled Halton sample of the
    current box, plus zero; built on first need, one cold solve each, for the
    field of that solve) and a cold inverse starts from the seed whose tip is
    nearest the target (with a small penalty on the current norm). A seed is
    a cold solve, the same ramp from zero that the verification of a cold
    inverse is, so a start near the target on the same branch. When a start
    does not reach the target (a local minimum at the current limits, or a
    fold), up to ``max_starts`` starts are tried in all, warm solves too
    falling back to the seeds, and the best verified result is returned.
    """

    def __init__(
        self,
        model: DeflectionModel,
        *,
        tolerance: float = 1e-5,
        direction_tolerance: float = 1e-3,
        direction_weight: float = 0.01,
        max_iterations: int = 60,
        current_tolerance: float = 2e-3,
        damping: float = 1e-3,
        initial_radius: float = 0.05,
        max_step: float = 0.1,
        branch_restarts: int = 3,
        seeds: int = 64,
        max_starts: int = 3,
    ) -> None:
        for name, value in (
            ("tolerance", tolerance),
            ("direction_tolerance", direction_tolerance),
            ("direction_weight", direction_weight),
            ("current_tolerance", current_tolerance),
            ("damping", damping),
            ("initial_radius", initial_radius),
            ("max_step", max_step),
        ):
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if isinstance(max_iterations, bool) or int(max_iterations) != max_iterations or max_iterations < 1:
            raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
        if isinstance(branch_restarts, bool) or int(branch_restarts) != branch_restarts or branch_restarts < 0:
            raise ValueError(f"branch_restarts must be a non-negative integer, got {branch_restarts!r}")
        self.model = model
        self.tolerance = float(tolerance)
        self.direction_tolerance = float(direction_tolerance)
        self.direction_weight = float(direction_weight)
        self.max_iterations = int(max_iterations)
        self.current_tolerance = float(current_tolerance)
        self.damping = float(damping)
        self.max_step = float(max_step)
        self.initial_radius = min(float(initial_radius), self.max_step)
        self.branch_restarts = int(branch_restarts)
        if isinstance(seeds, bool) or int(seeds) != seeds or seeds < 0:
            raise ValueError(f"seeds must be a non-negative integer, got {seeds!r}")
        self.seed_count = int(seeds)
        self.max_starts = max(1, int(max_starts))
        self._seeds: list[Solution] | None = None
        self.coil_names = model.coil_names
        self.max_currents = np.asarray(model.max_currents, dtype=float)
        self._last: Solution | None = None
        # Zero currents: no magnetic load whatever the field; the tip of a failed cold solve.
        self._unloaded = model.solve(np.zeros(len(self.coil_names)), np.zeros(3))

    # -- the warm state ----------------------------------------------------------

    @property
    def last_solution(self) -> Solution | None:
        """The warm state: the equilibrium the next solve starts from (and verifies against)."""
        return self._last

    @last_solution.setter
    def last_solution(self, solution: Solution | None) -> None:
        """Set the warm state: the equilibrium the commanded catheter is in (``None``: cold).

        A caller that does not command a result (out of reach, rate-limited)
        puts back the equilibrium of what it did command.
        """
        if solution is not None and solution.angles.shape != (self.model.segments, 3):
            raise ValueError(f"solution has {len(solution.angles)} segments, the model has {self.model.segments}")
        self._last = solution

    def reset(self) -> None:
        """Forget the warm state: the next solve is cold (from the ramp from zero currents)."""
        self._last = None

    def apply(self, currents: CurrentsLike, field: Sequence[float] | np.ndarray) -> Solution:
        """Forward-solve ``currents`` (A, within limits) from the warm state, which it becomes if it converges.

        For a caller that commands other currents than a result's (a rate
        limit): the returned solution is what a model node commanded from its
        current state computes, and the next inverse starts from it.
        ``ValueError`` for currents beyond the limits or a malformed field.
        """
        c = self.model.currents_vector(currents, enforce_limits=True)
        solution = self.model.solve(c, field, initial=self._last)
        if solution.converged and solution.stable:
            self._last = solution
        return solution

    # -- input checks ----------------------------------------------------------

    def check_target(
        self, target_position: Sequence[float] | np.ndarray, target_direction: Sequence[float] | np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The target (m, base frame) and unit direction, or ``ValueError`` naming the problem."""
        p = finite_vector3(target_position, "target_position")
        if p[2] <= 0.0:
            raise ValueError(
                f"target_position {p.tolist()} is at or behind the clamp (z = {p[2]:.6g} m <= 0); "
                "the catheter extends along +z of the base frame"
            )
        if target_direction is None:
            return p, None
        d = finite_vector3(target_direction, "target_direction")
        norm = float(np.linalg.norm(d))
        if norm < 1e-9:
            raise ValueError(f"target_direction must be a non-zero vector, got {d.tolist()}")
        return p, d / norm

    def reference_currents(self, initial: CurrentsLike | None) -> np.ndarray | None:
        if initial is None:
            return None
        return self.model.currents_vector(initial, enforce_limits=True)

    # -- solving ---------------------------------------------------------------

    def solve(
        self,
        target_position: Sequence[float] | np.ndarray,
        field: Sequence[float] | np.ndarray,
        target_direction: Sequence[float] | np.ndarray | None = None,
        initial: CurrentsLike | None = None,
    ) -> InverseResult:
        """Coil currents that put the tip at ``target_position`` (m, base frame) in ``field`` (T).

        ``target_direction`` (base frame, normalised here) asks the tip axis to
        point there as well. ``initial`` (name->A mapping or array in coil order)
        is both the first iterate and the reference: the result is a solution
        near it (without it, a small-norm solution, starting from the warm
        state's currents, or zero when cold). The forward solves start from the
        warm state either way. Raises ``ValueError`` for a malformed target,
        field or ``initial``, or a target at or behind the clamp; an
        unreachable target gives status ``"closest"``.
        """
        clock = time.perf_counter()
        target, direction = self.check_target(target_position, target_direction)
        b = self.model.field_vector(field)
        reference = self.reference_currents(initial)
        start = self._last
        run = _Run(target, direction, b, start)

        if reference is not None:
            i0 = reference.copy()
        elif start is not None:
            i0 = np.clip(start.currents, -self.max_currents, self.max_currents)
        else:
            i0 = np.zeros(len(self.coil_names))
        ref = np.zeros_like(i0) if reference is None else reference

        def starts() -> Iterator[_Point | None]:
            own = start is not None or reference is not None
            if own:
                yield self._first_point(i0, run)
            seeds = self._ranked_seeds(run, ref)
            if not own and not seeds:
                yield self._first_point(i0, run)
            for seed in seeds:
                yield self._point(seed.currents, seed, run, 1 if start is None else 2)

        iterations = 0
        reason = "the forward model did not converge at the starting currents"
        best: _Point | None = None
        for point in itertools.islice(starts(), self.max_starts):
            if iterations >= self.max_iterations:
                break
            if point is None:
                reason = "the forward model did not converge at the starting currents"
                continue
            # Each start gets its share of the iterations, so that one stuck start leaves some to the next.
            share = max(10, self.max_iterations // self.max_starts) if self.max_starts > 1 else self.max_iterations
            budget = min(self.max_iterations - iterations, share)
            point, used, reason = self._descend(point, ref, run, budget)
            iterations += used
            if point is not None and (best is None or self._better(point, best)):
                best = point
            if best is not None and self._reached(best):
                break

        if best is None:
            return self._failed(reason, clock, run)
        self._last = best.solution
        status = "reached" if self._reached(best) else "closest"
        reason = "within tolerance" if status == "reached" else f"target out of reach: {reason}"
        return self._result(best, status, reason, iterations, run.forward_solves, clock)

    def _first_point(self, i0: np.ndarray, run: _Run) -> _Point | None:
        """The first iterate at ``i0``: the start itself if it has these currents, else a solve from it."""
        start = run.start
        if start is not None and np.array_equal(start.currents, i0) and np.array_equal(start.field, run.field):
            return self._point(i0, start, run, hops=0)
        return self._evaluate(i0, start, 1, run)

    def _ranked_seeds(self, run: _Run, ref: np.ndarray) -> list[Solution]:
        """The seeds, nearest the target first (a current norm of 0.1 A counts as 2 mm)."""
        if self.seed_count == 0:
            return []
        seeds = self._seed_solutions(run.field)
        score = [
            float(np.sum((s.tip_position - run.target) ** 2) + (0.02 * np.linalg.norm(s.currents - ref)) ** 2)
            for s in seeds
        ]
        return [seeds[k] for k in np.argsort(score, kind="stable")]

    def prepare(self, field: Sequence[float] | np.ndarray) -> int:
        """Build the seeds of cold starts for ``field`` (T) now rather than in the first cold solve; their count."""
        return len(self._seed_solutions(self.model.field_vector(field)))

    def _seed_solutions(self, field: np.ndarray) -> list[Solution]:
        """Cold solutions at zero and at a scrambled Halton sample of the current box (built once per field)."""
        if self._seeds is not None and np.array_equal(self._seeds[0].field, field):
            return self._seeds
        from scipy.stats import qmc

        n = len(self.coil_names)
        sample = qmc.Halton(d=n, scramble=True, seed=0).random(self.seed_count)
        currents = np.vstack([np.zeros(n), (2.0 * sample - 1.0) * self.max_currents])
        seeds = []
        for c in currents:
            sol = self.model.solve(c, field)
            if sol.converged and sol.stable:
                seeds.append(sol)
        self._seeds = seeds
        return seeds

    def _descend(self, point: _Point, ref: np.ndarray, run: _Run, budget: int) -> tuple[_Point | None, int, str]:
        """Iterate from ``point`` and verify from the start: (verified point or None, iterations, reason)."""
        iterations = 0
        best: _Point | None = None
        reason = ""
        for attempt in range(self.branch_restarts + 1):
            point, used, reason = self._iterate(point, ref, run, budget - iterations)
            iterations += used
            jumped = False
            if point.hops > 1:
                # The tip these currents give from the start (module docstring).
                verified = self._evaluate(point.currents, run.start, 1, run)
                if verified is None:
                    reason = "the forward model did not converge from the start equilibrium for these currents"
                    break
                jump = float(np.linalg.norm(verified.solution.tip_position - point.solution.tip_position))
                point = verified
                if jump > 0.1 * self.tolerance:
                    jumped = True
                    reason = f"another equilibrium {jump * 1e3:.3g} mm away for these currents (hysteresis)"
            if best is None or self._better(point, best):
                best = point
            if not jumped or self._reached(point) or iterations >= budget or attempt == self.branch_restarts:
                break
            # Continue from the verified equilibrium, preferring currents near it:
            # a short path in current space that stays on its branch.
            ref = point.currents.copy()
        return best, iterations, reason

    def _better(self, a: _Point, b: _Point) -> bool:
        """Whether verified point ``a`` is nearer the target than ``b`` (position, then direction)."""
        ra, rb = self._reached(a), self._reached(b)
        if ra != rb:
            return ra
        return float(a.residual @ a.residual) < float(b.residual @ b.residual)

    def _evaluate(self, currents: np.ndarray, previous: Solution | None, hops: int, run: _Run) -> _Point | None:
        """A forward solve warm-started from ``previous`` (cold without it), or ``None`` if it fails."""
        run.forward_solves += 1
        sol = self.model.solve(currents, run.field, initial=previous)
        if not sol.converged:
            return None
        return self._point(currents, sol, run, hops)

    def _iterate(self, point: _Point, ref: np.ndarray, run: _Run, budget: int) -> tuple[_Point, int, str]:
        """Bounded damped least squares in a trust region from ``point``: (last point, iterations, reason)."""
        stage = 0
        point.cost = self._cost(point, ref, _MU_STAGES[stage])
        radius = self.initial_radius
        iterations = 0
        history = [point.position_error]  # after each iteration
        while True:
            mu = _MU_STAGES[stage]
            if self._reached(point):
                # Stop on target: polishing the null space all the way to the
                # exact minimum-norm currents moves the catheter far along its
                # multistable equilibria for little gain; the regularisation
                # has already pulled the currents towards the reference.
                return point, iterations, "within tolerance"
            if iterations >= budget:
                return point, iterations, f"iteration limit ({self.max_iterations}) reached"
            if len(history) > _STALL_ITERATIONS and (
                history[-_STALL_ITERATIONS - 1] - history[-1] < max(_STALL_GAIN * history[-1], 0.1 * self.tolerance)
            ):
                # Out of reach: the tip has stopped approaching the target while
                # the currents slide along their limits.
                return point, iterations, f"no progress in {_STALL_ITERATIONS} iterations"
            step = self._step(point, ref, mu, radius)
            size = float(np.max(np.abs(step)))
            if size <= 1e-2 * self.current_tolerance:
                # Stationary for this mu: cut the regularisation, which may
                # hold the tip off the target; else the target is out of reach.
                if stage + 1 < len(_MU_STAGES):
                    stage += 1
                    point.cost = self._cost(point, ref, _MU_STAGES[stage])
                    continue
                return point, iterations, "no descent direction within the current limits"
            iterations += 1
            predicted = point.cost - self._model_cost(point, step, ref, mu)
            trial = self._evaluate(
                np.clip(point.currents + step, -self.max_currents, self.max_currents),
                point.solution,
                point.hops + 1,
                run,
            )
            if trial is not None:
                trial.cost = self._cost(trial, ref, mu)
            if trial is not None and (trial.stable or not point.stable) and trial.cost < point.cost:
                rho = (point.cost - trial.cost) / max(predicted, 1e-300)
                if rho > 0.75 and size >= 0.9 * radius:
                    radius = min(2.0 * radius, self.max_step)
                elif rho < 0.25:
                    radius = 0.5 * size
                point = trial
            else:
                # No forward solution, an unstable one, or no decrease: shrink.
                radius = 0.25 * size
                if radius <= 1e-2 * self.current_tolerance:
                    return point, iterations, "no descent direction within the current limits"
            history.append(point.position_error)

    # -- pieces ----------------------------------------------------------------

    def _point(self, currents: np.ndarray, sol: Solution, run: _Run, hops: int) -> _Point:
        """The residual (position error, m; weighted axis error) and its exact Jacobian."""
        tip = self.model.tip_jacobian(sol)
        residual = sol.tip_position - run.target
        position_error = float(np.linalg.norm(residual))
        jacobian = tip[:3]
        direction_error = None
        if run.direction is not None:
            # d(axis) = omega x axis for a base-frame rotation omega.
            axis = sol.tip_rotation[:, 2]
            residual = np.concatenate([residual, self.direction_weight * (axis - run.direction)])
            jacobian = np.vstack([jacobian, -self.direction_weight * hat(axis) @ tip[3:]])
            angle = np.arctan2(np.linalg.norm(np.cross(axis, run.direction)), float(axis @ run.direction))
            direction_error = float(angle)
        return _Point(currents.copy(), sol, residual, jacobian, position_error, direction_error, hops)

    @staticmethod
    def _cost(point: _Point, ref: np.ndarray, mu: float) -> float:
        return float(point.residual @ point.residual + mu**2 * np.sum((point.currents - ref) ** 2))

    @staticmethod
    def _model_cost(point: _Point, step: np.ndarray, ref: np.ndarray, mu: float) -> float:
        r = point.residual + point.jacobian @ step
        return float(r @ r + mu**2 * np.sum((point.currents + step - ref) ** 2))

    def _step(self, point: _Point, ref: np.ndarray, mu: float, radius: float) -> np.ndarray:
        """The bounded damped least squares step (bounded-variable least squares)."""
        jacobian = point.jacobian
        n = len(point.currents)
        damping = self.damping * max(float(np.linalg.norm(jacobian)), 1e-12)
        blocks = [jacobian, damping * np.eye(n)]
        rhs = [-point.residual, np.zeros(n)]
        if mu > 0.0:
            blocks.append(mu * np.eye(n))
            rhs.append(mu * (ref - point.currents))
        # Floating point can put a current a hair beyond its limit after clipping.
        lower = np.clip(-self.max_currents - point.currents, -radius, 0.0)
        upper = np.clip(self.max_currents - point.currents, 0.0, radius)
        solution = lsq_linear(np.vstack(blocks), np.concatenate(rhs), bounds=(lower, upper), method="bvls")
        return np.clip(solution.x, lower, upper)

    def _reached(self, point: _Point) -> bool:
        if point.position_error > self.tolerance:
            return False
        return point.direction_error is None or point.direction_error <= self.direction_tolerance

    def _result(
        self, point: _Point, status: str, reason: str, iterations: int, forward_solves: int, clock: float
    ) -> InverseResult:
        currents = point.solution.currents
        if np.any(np.abs(currents) > self.max_currents):
            raise AssertionError(f"inverse produced currents beyond the limits: {currents.tolist()}")
        return InverseResult(
            currents={name: float(c) for name, c in zip(self.coil_names, currents, strict=True)},
            tip_position=point.solution.tip_position.copy(),
            tip_rotation=point.solution.tip_rotation.copy(),
            position_error=point.position_error,
            direction_error=point.direction_error,
            status=status,
            reason=reason,
            iterations=iterations,
            forward_solves=forward_solves,
            solve_time=time.perf_counter() - clock,
            solution=point.solution,
        )

    def _failed(self, reason: str, clock: float, run: _Run) -> InverseResult:
        """Status ``failed``: the start's currents and tip (zero and straight when cold), no NaN."""
        start = run.start
        if start is not None:
            currents = np.clip(start.currents, -self.max_currents, self.max_currents)
            position, rotation = start.tip_position.copy(), start.tip_rotation.copy()
        else:
            currents = np.zeros(len(self.coil_names))
            position, rotation = self._unloaded.tip_position.copy(), self._unloaded.tip_rotation.copy()
        direction_error = None
        if run.direction is not None:
            axis = rotation[:, 2]
            direction_error = float(np.arctan2(np.linalg.norm(np.cross(axis, run.direction)), axis @ run.direction))
        return InverseResult(
            currents={name: float(c) for name, c in zip(self.coil_names, currents, strict=True)},
            tip_position=position,
            tip_rotation=rotation,
            position_error=float(np.linalg.norm(position - run.target)),
            direction_error=direction_error,
            status="failed",
            reason=reason,
            iterations=0,
            forward_solves=run.forward_solves,
            solve_time=time.perf_counter() - clock,
            solution=None,
        )
