"""The inverse: coil currents that put the catheter's tip on a target.

Liu et al. (IEEE/ASME Trans. Mechatronics 22(4), 2017) invert the Jacobian from
coil currents to tip position iteratively with damped least squares (DLS). We do
the same, as a bounded damped least squares iteration on the tip residual in a
trust region of current space (:mod:`magcath_ros.model.dls`), on the exact
Jacobian from implicit differentiation of the converged equilibrium
(:mod:`magcath_ros.model.tip_objective`), every forward solve warm-started from
the previous iterate's equilibrium. The solver keeps the last solution (its
*warm state*), so that a target that moves a little is solved in a few forward
solves; cold inverses start from stored cold solutions
(:mod:`magcath_ros.model.inverse_seeds`). The iteration stops as soon as the
tip is within the tolerance.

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

Out of reach. A start that does not reach the target is followed by the seeds
(a local minimum at the current limits may hide a branch that reaches it), so a
target out of reach costs every start its share of the iterations. The distance
from a target to the set of reachable tips is 1-Lipschitz in the target: if a
search with all its starts, each descent stopped at a closest tip rather than
on its share of the iterations, found no tip nearer than ``e`` to a target
``g``, then, as far as that verdict holds, no tip is nearer than
``e - |g' - g|`` to a target ``g'``. (A search whose descents ran out of
iterations gives a verdict for its own target only, within the tolerance: the
same target solved again, as a node that re-solves a held target does.) The
solver keeps the verdicts of its last full searches that ended out of reach
(:class:`ReachBound`, in :class:`ReachVerdicts`, per field, for targets without
a direction; kept across warm states, forgotten on :meth:`InverseSolver.reset`)
and corrects each one by every tip it finds later (``e`` becomes that tip's
distance from ``g`` if it is nearer). When the own start of a later solve ends
at a tip whose distance ``d`` is within ``reach_slack`` (m) of the verdicts'
lower bound (``d - bound <= reach_slack``, with the bound beyond the tolerance),
no start can come nearer by more than ``reach_slack``, and the seeds are not
tried: the result is ``"closest"`` and its reason says so. The distance it
reports is that of the verified tip, as always. The slack is a distance, not a
fraction of ``d``: a fraction let a target 40 mm out of reach be answered up to
4 mm farther than the seeds would have come. The rule is as strong as the
verdicts, the same evidence as the ``"closest"`` status itself: where a
search's closest tip was not the nearest reachable one (a local minimum that
every start missed), the bound is too high, and a later target that more starts
would have come nearer to gets the own start's answer. In practice the rule
fires for a target solved again from its own answer (a held target: the bound
is that answer's distance); for a target that moved by a step ``s`` the bound
is ``s`` lower, and a slack below the step leaves the seeds to decide.

Why out-of-reach descents are long. The nearest tip is on the edge of the
workspace, which within the current limits is mostly a fold of the equilibria
(where the catheter snaps), not a bound of the currents. There the linearised
model keeps predicting millimetres of gain that the trial steps, past the fold,
do not realise; the trust region shrinks and the descent creeps along the fold
until its share of the iterations or the stall test ends it.

Why no cheaper stopping rule. A sound rule stops a descent only where it
cannot reach the target any more; nothing the iteration knows bounds that.

- The linearised model bounds nothing. With ``d`` the distance and ``G`` the
  gain it predicts for the best step within the limits
  (:meth:`DampedLeastSquares.predicted_gain`), neither "the model's nearest
  tip is beyond the tolerance", ``d - G > tolerance``, nor "the model predicts
  less than the slack", ``G < reach_slack``, rules a target out: both hold at
  iterates of descents that go on to reach it. Nor is there a Lipschitz bound
  on what the remaining steps can gain: the tip's Jacobian
  ``-(dF/dq)^-1 dF/di`` (implicit differentiation) has none near a fold, where
  ``dF/dq`` is singular, and that is where these descents are.
- The verdicts bound nothing in a walk. A floor ``d - B <= reach_slack`` inside
  the descents, with ``B = max_v (e_v - |g' - g_v|)``, never fires there: a step
  ``s`` lowers ``B`` by ``s`` (the triangle inequality is tight only towards the
  nearest tip) while a target leaving the workspace gets farther. Taken before
  the own start's descent, it would fire at once for a held target, but a
  verdict is what a search found, not a bound: re-solving a held target from
  its answer comes nearer than that by more than ``reach_slack`` on some
  targets, and can even reach it.

bench/inverse_stopping.py replays each of these rules on the walk's descents.
Nor can the seeds be left out: on some out-of-reach steps they come far nearer
than the own start, and nothing in the own start's descent tells those steps
apart. Each :class:`InverseResult` lists
its descents (:class:`Descent`) with the rule that ended each;
bench/inverse_bench.py tabulates them.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from magcath_ros.model.boxqp import bounded_quadratic
from magcath_ros.model.dls import DampedLeastSquares
from magcath_ros.model.inverse_seeds import SeedBank
from magcath_ros.model.solver import CurrentsLike, DeflectionModel, Solution, finite_vector3
from magcath_ros.model.tip_objective import Point, TipObjective, axis_angle


@dataclass(frozen=True)
class ReachBound:
    """The verdict of a full search (all starts) that found ``target`` (m, base frame) out of
    reach in ``field`` (T): no tip it found is nearer than ``distance`` (m). It counts for
    targets within ``radius`` (m) of ``target``: everywhere when every descent of the search
    stopped at a closest tip, only for the same target (within the tolerance) when some ran
    out of iterations."""

    field: np.ndarray
    target: np.ndarray
    distance: float
    radius: float = np.inf

    def margin(self, target: np.ndarray, field: np.ndarray) -> float:
        """A lower bound (m) on the distance from ``target`` to the tips this verdict covers
        (``-inf`` in another field or beyond ``radius``): ``distance - |target - self.target|``."""
        offset = float(np.linalg.norm(target - self.target))
        if offset > self.radius or not np.array_equal(field, self.field):
            return -np.inf
        return self.distance - offset

    def corrected(self, tip: np.ndarray, field: np.ndarray) -> ReachBound:
        """The verdict with ``tip`` (m, a verified tip in ``field``) among the tips found: no
        nearer than that tip if it is nearer than ``distance``."""
        if not np.array_equal(field, self.field):
            return self
        distance = float(np.linalg.norm(tip - self.target))
        return self if distance >= self.distance else ReachBound(self.field, self.target, distance, self.radius)


class ReachVerdicts:
    """The verdicts (:class:`ReachBound`) of the last ``limit`` full searches that ended out of
    reach, the newest last, each corrected by every tip found since; a verdict that a tip puts
    within ``tolerance`` (m) of its target is dropped (module docstring)."""

    def __init__(self, limit: int, tolerance: float) -> None:
        self.limit, self.tolerance = limit, tolerance
        self._bounds: list[ReachBound] = []

    def __iter__(self) -> Iterator[ReachBound]:
        return iter(self._bounds)

    def margin(self, target: np.ndarray, field: np.ndarray) -> float:
        """The least distance (m) from ``target`` to a tip that the verdicts allow in ``field`` (``-inf``: none)."""
        return max((v.margin(target, field) for v in self._bounds), default=-np.inf)

    def correct(self, tip: np.ndarray, field: np.ndarray) -> None:
        """Every verdict corrected by ``tip`` (m, a verified tip in ``field``)."""
        corrected = (v.corrected(tip, field) for v in self._bounds)
        self._bounds = [v for v in corrected if v.distance > self.tolerance]

    def add(self, verdict: ReachBound) -> None:
        """Keep ``verdict``, the newest, forgetting the oldest beyond ``limit``."""
        if self.limit > 0:
            self._bounds.append(verdict)
            del self._bounds[: -self.limit]

    def clear(self) -> None:
        self._bounds = []


@dataclass(frozen=True)
class Descent:
    """One start's descent within a solve: ``start`` is ``"own"`` (the warm state or the
    caller's ``initial``), ``"seed"`` (a stored cold solution) or ``"zero"`` (zero currents,
    a cold solve without seeds); ``iterations`` its damped least squares steps, ``reason``
    the rule that ended it (``"within tolerance"``, ``"iteration limit ..."``, ``"no progress
    in ..."``, ``"no descent direction ..."``, ``"trust region below ..."``, or a jump to
    another equilibrium);
    ``position_error`` (m) the distance of its verified tip from the target (``None`` if
    its verification failed); ``predicted_gain`` (m) for a descent that did not reach the
    target, what the linearised model at its last iterate still predicted for the best step
    within the current limits (:meth:`DampedLeastSquares.predicted_gain`), else ``None``."""

    start: str
    iterations: int
    reason: str
    position_error: float | None = None
    predicted_gain: float | None = None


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
    is ``None``. ``descents`` lists the starts tried, in order (:class:`Descent`).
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
    descents: tuple[Descent, ...] = ()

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
class _Search:
    """One solve's search over its starts: the best verified point so far, the iterations used,
    the last descent's reason, the descents; ``full_search`` False where the verdicts left the
    seeds out, ``settled`` False once a descent ended on its share of the iterations, ``bound``
    (m) the verdicts' least distance after the own start."""

    objective: TipObjective
    ref: np.ndarray  # A: the reference currents of the regularisation
    best: Point | None = None
    iterations: int = 0
    reason: str = "the forward model did not converge at the starting currents"
    descents: list[Descent] = dataclasses.field(default_factory=list)
    full_search: bool = True
    settled: bool = True
    bound: float = -np.inf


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
    verified equilibrium after landing on another one; ``trial_iterations``
    bounds the Newton iterations of a trial iterate's forward solve (see
    :class:`~magcath_ros.model.tip_objective.TipObjective`).

    Starts. A cold inverse starts from the nearest of ``seeds`` stored cold
    solutions plus zero (:class:`~magcath_ros.model.inverse_seeds.SeedBank`,
    built on first need for the field of that solve). When a start
    does not reach the target (a local minimum at the current limits, or a
    fold), up to ``max_starts`` starts are tried in all, warm solves too
    falling back to the seeds, and the best verified result is returned,
    except where the verdicts of the last full searches put the target out of
    reach and the own start's tip within ``reach_slack`` (m, default 1e-4 =
    0.1 mm) of the least distance they allow (:class:`ReachBound`, the module
    docstring): then the seeds are not tried. ``reach_slack = 0`` tries them
    unless the own start is as near as the verdicts allow; ``reach_verdicts =
    0`` always. ``reach_verdicts`` bounds how many verdicts are kept.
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
        trial_iterations: int = 40,
        reach_slack: float = 1e-4,
        reach_verdicts: int = 8,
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
        if not (np.isfinite(reach_slack) and reach_slack >= 0.0):
            raise ValueError(f"reach_slack must be a non-negative distance (m), got {reach_slack!r}")
        if isinstance(reach_verdicts, bool) or int(reach_verdicts) != reach_verdicts or reach_verdicts < 0:
            raise ValueError(f"reach_verdicts must be a non-negative integer, got {reach_verdicts!r}")
        if isinstance(branch_restarts, bool) or int(branch_restarts) != branch_restarts or branch_restarts < 0:
            raise ValueError(f"branch_restarts must be a non-negative integer, got {branch_restarts!r}")
        #: The settings this solver was built with (:meth:`with_model` builds another with them).
        self.settings = dict(tolerance=tolerance, direction_tolerance=direction_tolerance,
                             direction_weight=direction_weight, max_iterations=max_iterations,
                             current_tolerance=current_tolerance, damping=damping, initial_radius=initial_radius,
                             max_step=max_step, branch_restarts=branch_restarts, seeds=seeds, max_starts=max_starts,
                             trial_iterations=trial_iterations, reach_slack=reach_slack,
                             reach_verdicts=reach_verdicts)  # fmt: skip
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
        self.reach_slack = float(reach_slack)
        self.reach_verdicts = int(reach_verdicts)
        if isinstance(seeds, bool) or int(seeds) != seeds or seeds < 0:
            raise ValueError(f"seeds must be a non-negative integer, got {seeds!r}")
        self.seed_count = int(seeds)
        self.max_starts = max(1, int(max_starts))
        self.coil_names = model.coil_names
        self.max_currents = np.asarray(model.max_currents, dtype=float)
        self.seeds = SeedBank(model, self.seed_count)
        self.trial_model = model.with_max_iterations(min(int(trial_iterations), model.max_iterations))
        self.iteration = DampedLeastSquares(
            max_currents=self.max_currents,
            damping=self.damping,
            initial_radius=self.initial_radius,
            max_step=self.max_step,
            current_tolerance=self.current_tolerance,
            tolerance=self.tolerance,
        )
        self._last: Solution | None = None
        self._verdicts = ReachVerdicts(self.reach_verdicts, self.tolerance)
        # Zero currents: no magnetic load whatever the field; the tip of a failed cold solve.
        self._unloaded = model.solve(np.zeros(len(self.coil_names)), np.zeros(3))
        # Load the compiled kernels the iteration uses now (once per process),
        # so that the first target is answered as fast as the others.
        model.load_kernels(sensitivities=True)
        bounded_quadratic(np.eye(1), np.zeros(1), -np.ones(1), np.ones(1))

    def with_model(self, model: DeflectionModel) -> InverseSolver:
        """A solver with this one's settings for another model of the catheter (an online calibration's),
        cold: no warm state, its seeds built when first needed or by :meth:`prepare`."""
        return InverseSolver(model, **self.settings)

    # -- the warm state ----------------------------------------------------------

    @property
    def last_solution(self) -> Solution | None:
        """The warm state: the equilibrium the next solve starts from (and verifies against)."""
        return self._last

    @last_solution.setter
    def last_solution(self, solution: Solution | None) -> None:
        """Set the warm state: the equilibrium the commanded catheter is in (``None``: cold),
        for a caller that commands currents of its own (the closed loop's corrections)."""
        if solution is not None and solution.angles.shape != (self.model.segments, 3):
            raise ValueError(f"solution has {len(solution.angles)} segments, the model has {self.model.segments}")
        self._last = solution

    def commit(self, result: InverseResult) -> None:
        """The warm state becomes ``result``'s equilibrium: the caller commands its currents
        (after a :meth:`solve` without ``commit``). A failed result has none and changes nothing."""
        if result.status != "failed" and result.solution is not None:
            self.last_solution = result.solution

    def reset(self) -> None:
        """Forget the warm state and the out-of-reach verdicts: the next solve is cold (from
        the ramp from zero currents) and tries every start."""
        self._last = None
        self._verdicts.clear()

    @property
    def verdicts(self) -> tuple[ReachBound, ...]:
        """The out-of-reach verdicts of the last full searches, the newest last (module docstring)."""
        return tuple(self._verdicts)

    def reach_margin(self, target: np.ndarray, field: np.ndarray) -> float:
        """The least distance (m) from ``target`` to a tip that the verdicts allow in ``field`` (``-inf``: none)."""
        return self._verdicts.margin(target, field)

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
        commit: bool = True,
    ) -> InverseResult:
        """Coil currents that put the tip at ``target_position`` (m, base frame) in ``field`` (T).

        With ``commit`` the warm state becomes the result's equilibrium; without it the
        warm state stays, for a caller that may not command the result (out of reach,
        rate-limited): it calls :meth:`commit` with the result it commands, or
        :meth:`apply` with the currents it commands instead.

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
        objective = TipObjective(
            self.model, target, direction, b, start,
            trial_model=self.trial_model,
            direction_weight=self.direction_weight,
            tolerance=self.tolerance,
            direction_tolerance=self.direction_tolerance,
        )  # fmt: skip

        if reference is not None:
            i0 = reference.copy()
        elif start is not None:
            i0 = np.clip(start.currents, -self.max_currents, self.max_currents)
        else:
            i0 = np.zeros(len(self.coil_names))
        search = _Search(objective, np.zeros_like(i0) if reference is None else reference)
        own = start is not None or reference is not None
        for kind, point in itertools.islice(self._starts(search, i0, own), self.max_starts):
            if search.iterations >= self.max_iterations:
                break
            if point is None:
                search.reason = "the forward model did not converge at the starting currents"
                continue
            self._descend_from(search, kind, point)
            if search.best is not None and objective.reached(search.best):
                break
        return self._answer(search, commit, clock)

    def _starts(self, search: _Search, i0: np.ndarray, own: bool) -> Iterator[tuple[str, Point | None]]:
        """The starts of ``search`` in order, each a kind (:class:`Descent`) and its first point (``None``
        where it does not solve): the own start at ``i0`` (with ``own``), then the seeds nearest the
        target, unless the verdicts leave the own start's answer no tip to come nearer to."""
        objective = search.objective
        target, b = objective.position, objective.field
        if own:
            yield "own", self._first_point(i0, objective)
            if search.best is not None and objective.direction is None:
                # No start comes nearer than the verdicts allow (module docstring), corrected
                # by this tip first, so that the bound is at most its distance.
                self._update_verdicts(search.best, target, b, verdict=False)
                search.bound = self.reach_margin(target, b)
                if search.bound > self.tolerance and search.best.position_error - search.bound <= self.reach_slack:
                    search.full_search = False
                    return
        seeds = self.seeds.ranked(target, b, search.ref)
        if not own and not seeds:
            yield "zero", self._first_point(i0, objective)
        for seed in seeds:
            yield "seed", objective.point(seed.currents, seed, 1 if objective.start is None else 2)

    def _descend_from(self, search: _Search, kind: str, point: Point) -> None:
        """One start's descent from ``point`` on its share of the iterations, recorded in ``search``."""
        # Each start gets its share of the iterations, so that one stuck start leaves some to the next.
        share = max(10, self.max_iterations // self.max_starts) if self.max_starts > 1 else self.max_iterations
        budget = min(self.max_iterations - search.iterations, share)
        point, used, search.reason, gain = self._descend(point, search.ref, search.objective, budget)
        error = None if point is None else point.position_error
        search.descents.append(Descent(kind, used, search.reason, error, gain))
        search.iterations += used
        # A verdict beyond its own target needs descents that stopped at a closest tip, not on the budget.
        search.settled = search.settled and used < budget
        if point is not None and (search.best is None or search.objective.better(point, search.best)):
            search.best = point

    def _answer(self, search: _Search, commit: bool, clock: float) -> InverseResult:
        """The result of a finished ``search`` (committed as the warm state with ``commit``), and its verdict."""
        objective, best, reason = search.objective, search.best, search.reason
        descents = tuple(search.descents)
        if best is None:
            return self._failed(reason, clock, objective, descents)
        if commit:
            self._last = best.solution
        status = "reached" if objective.reached(best) else "closest"
        verdict = search.full_search and status == "closest" and objective.direction is None
        self._update_verdicts(
            best, objective.position, objective.field, verdict, np.inf if search.settled else self.tolerance
        )
        if status == "reached":
            reason = "within tolerance"
        elif search.full_search:
            reason = f"target out of reach: {reason}"
        else:
            reason = (
                f"target out of reach: the last full searches leave no tip nearer than {search.bound * 1e3:.4g} mm, "
                f"this one is {best.position_error * 1e3:.4g} mm away, so the seeds were not tried: {reason}"
            )
        return self._result(best, status, reason, search.iterations, objective.forward_solves, clock, descents)

    def _update_verdicts(
        self, best: Point, target: np.ndarray, field: np.ndarray, verdict: bool, radius: float = np.inf
    ) -> None:
        """Correct the verdicts by ``best``'s tip (dropping those it puts within the tolerance of
        their target); with ``verdict``, add the full search's own, counting within ``radius`` (m)."""
        self._verdicts.correct(best.solution.tip_position, field)
        if verdict:
            self._verdicts.add(ReachBound(field.copy(), target.copy(), best.position_error, radius))

    def _first_point(self, i0: np.ndarray, objective: TipObjective) -> Point | None:
        """The first iterate at ``i0``: the start itself if it has these currents, else a solve from it."""
        start = objective.start
        if start is not None and np.array_equal(start.currents, i0) and np.array_equal(start.field, objective.field):
            return objective.point(i0, start, hops=0)
        return objective.evaluate(i0, start, 1)

    def prepare(self, field: Sequence[float] | np.ndarray) -> int:
        """Build the seeds of cold starts for ``field`` (T) now rather than in the first cold solve; their count."""
        return len(self.seeds.solutions(self.model.field_vector(field)))

    def _descend(
        self, point: Point, ref: np.ndarray, objective: TipObjective, budget: int
    ) -> tuple[Point | None, int, str, float | None]:
        """Iterate from ``point`` and verify from the start: (verified point or None, iterations,
        reason, the gain the model still predicted where the last iteration stopped short)."""
        iterations = 0
        best: Point | None = None
        reason = ""
        gain = None
        for attempt in range(self.branch_restarts + 1):
            point, used, reason = self.iteration.iterate(point, ref, objective, budget - iterations)
            iterations += used
            gain = None if objective.reached(point) else self.iteration.predicted_gain(point, ref)
            jumped = False
            if point.hops > 1:
                # The tip these currents give from the start (module docstring).
                verified = objective.evaluate(point.currents, objective.start, 1)
                if verified is None:
                    reason = "the forward model did not converge from the start equilibrium for these currents"
                    break
                jump = float(np.linalg.norm(verified.solution.tip_position - point.solution.tip_position))
                point = verified
                if jump > 0.1 * self.tolerance:
                    jumped = True
                    reason = f"another equilibrium {jump * 1e3:.3g} mm away for these currents (hysteresis)"
            if best is None or objective.better(point, best):
                best = point
            if not jumped or objective.reached(point) or iterations >= budget or attempt == self.branch_restarts:
                break
            # Continue from the verified equilibrium, preferring currents near it:
            # a short path in current space that stays on its branch.
            ref = point.currents.copy()
        return best, iterations, reason, gain

    def _result(
        self,
        point: Point,
        status: str,
        reason: str,
        iterations: int,
        forward_solves: int,
        clock: float,
        descents: tuple[Descent, ...],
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
            descents=descents,
        )

    def _failed(
        self, reason: str, clock: float, objective: TipObjective, descents: tuple[Descent, ...]
    ) -> InverseResult:
        """Status ``failed``: the start's currents and tip (zero and straight when cold), no NaN."""
        start = objective.start
        if start is not None:
            currents = np.clip(start.currents, -self.max_currents, self.max_currents)
            position, rotation = start.tip_position.copy(), start.tip_rotation.copy()
        else:
            currents = np.zeros(len(self.coil_names))
            position, rotation = self._unloaded.tip_position.copy(), self._unloaded.tip_rotation.copy()
        direction_error = None
        if objective.direction is not None:
            direction_error = axis_angle(rotation[:, 2], objective.direction)
        return InverseResult(
            currents={name: float(c) for name, c in zip(self.coil_names, currents, strict=True)},
            tip_position=position,
            tip_rotation=rotation,
            position_error=float(np.linalg.norm(position - objective.position)),
            direction_error=direction_error,
            status="failed",
            reason=reason,
            iterations=0,
            forward_solves=objective.forward_solves,
            solve_time=time.perf_counter() - clock,
            solution=None,
            descents=descents,
        )
