"""The forward solve: coil currents and field in, catheter shape out.

"Given the coil currents, the simultaneous numerical solution of deflection
model equations (20) for all of the segments together with the mechanical
equilibrium equations (3-12) would yield the deflection and torsion angles for
all segments" (Section III-B). :class:`DeflectionModel` does that with Newton's
method on the exact Jacobian (:mod:`magcath_ros.model.equilibrium`), and with
load continuation from the unloaded straight catheter whenever a direct Newton
solve does not converge cleanly, so that a cold solve lands on the equilibrium
that ramping the currents up from zero reaches.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from magcath_ros.model.catheter import Catheter
from magcath_ros.model.discretisation import layout_loads, node_arc_lengths
from magcath_ros.model.equilibrium import SCHEMES, Equilibrium, Kinematics, Loads
from magcath_ros.model.jacobian import BandedFactor

# Points on the continuation path short of the full load need only stay on
# the branch, not meet the final tolerance.
_PATH_RTOL = 1e-6
# Tip turn (rad) of the linear response that the first load step of a cold
# solve aims at.
_FIRST_TURN = 1.0
# A Newton step whose angles sum to less than this (rad) is exempt from the
# contraction test.
_TINY_TURN = 0.02
# The kick (rad, largest segment angle) along the unstable mode that takes
# the catheter off an unstable straight equilibrium.
_KICK = 1e-3
# Newton iterations allowed for one continuation step before it is halved.
_STEP_ITERATIONS = 10

CurrentsLike = Mapping[str, float] | Sequence[float] | np.ndarray


@dataclass(frozen=True)
class Solution:
    """One equilibrium of the catheter (SI units, base frame).

    ``positions[k]`` and ``rotations[k]`` are the end points and frames of the
    segments from the clamp (k = 0) to the tip (k = N); ``angles[k]`` are
    theta_x, theta_y, theta_z of segment k (rad, eq. (20)). ``residual`` is the
    largest equilibrium residual (N m); ``converged`` says whether it met the
    tolerance, and ``message`` why not when it did not. ``stable`` is False for
    an equilibrium past a fold or bifurcation (e.g. a coil pushed beyond
    anti-alignment with the field), which the real catheter would leave.
    """

    positions: np.ndarray  # (N+1, 3) m
    rotations: np.ndarray  # (N+1, 3, 3) R_base_node
    angles: np.ndarray  # (N, 3) rad
    converged: bool
    iterations: int
    residual: float  # N m
    solve_time: float  # s
    currents: np.ndarray  # (n_coils,) A, in the model's coil order
    field: np.ndarray  # (3,) T, base frame
    message: str = ""
    stable: bool = True  # det of the Jacobian has the unloaded catheter's sign
    continuation_steps: int = field(default=0, compare=False)
    # The factorised Jacobian of the last Newton step and the frames of the
    # solution, both reused by warm starts.
    _factor: BandedFactor | None = field(default=None, compare=False, repr=False)
    _kinematics: Kinematics | None = field(default=None, compare=False, repr=False)

    @property
    def tip_position(self) -> np.ndarray:
        return self.positions[-1]

    @property
    def tip_rotation(self) -> np.ndarray:
        return self.rotations[-1]

    def to_dict(self) -> dict:
        """A JSON-ready summary (lists of floats, SI units as its ``units`` entry says).

        ``stable`` is False for an equilibrium the real catheter would leave; ``message``
        says why, or why the solve did not converge."""
        return {
            "positions": self.positions.tolist(),
            "tip_position": self.tip_position.tolist(),
            "tip_rotation": self.tip_rotation.tolist(),
            "converged": self.converged,
            "stable": self.stable,
            "iterations": self.iterations,
            "residual": self.residual,
            "solve_time": self.solve_time,
            "message": self.message,
            "units": {
                "positions": "m, base frame, clamp to tip",
                "tip_position": "m, base frame",
                "tip_rotation": "rotation matrix R_base_tip (columns: tip axes in the base frame)",
                "residual": "N m",
                "solve_time": "s",
            },
        }


@dataclass
class _Newton:
    """Outcome of one Newton run, with the factorisation it last used."""

    state: Equilibrium
    converged: bool
    iterations: int
    factor: BandedFactor | None


class DeflectionModel:
    """The catheter split into ``segments`` segments under one ``scheme``.

    ``scheme="midpoint"`` (default) is our second-order scheme;
    ``scheme="paper"`` the published discretisation (see
    :mod:`magcath_ros.model.equilibrium`). ``rtol`` is the residual tolerance
    relative to the largest load or elastic moment; ``max_iterations`` bounds
    the Newton iterations of one solve, continuation included.
    """

    def __init__(
        self,
        catheter: Catheter,
        segments: int = 27,
        scheme: str = "midpoint",
        *,
        rtol: float = 1e-10,
        max_iterations: int = 200,
    ) -> None:
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
        if isinstance(segments, bool) or not isinstance(segments, (int, np.integer)) or segments < 1:
            raise ValueError(f"segments must be a positive integer, got {segments!r}")
        if not (np.isfinite(rtol) and 0.0 < rtol < 1.0):
            raise ValueError(f"rtol must lie in (0, 1), got {rtol!r}")
        if max_iterations < 1:
            raise ValueError(f"max_iterations must be at least 1, got {max_iterations!r}")
        self.catheter = catheter
        self.segments = int(segments)
        self.scheme = scheme
        self.rtol = float(rtol)
        self.max_iterations = int(max_iterations)
        self.arc_lengths = node_arc_lengths(catheter, self.segments)
        self.layout = layout_loads(catheter, self.arc_lengths)
        self.segment_lengths = self.layout.segment_lengths
        self.coil_names: tuple[str, ...] = catheter.coil_names
        self.max_currents = np.array([c.max_current for c in catheter.coils])
        self.stiffness = self.section_stiffness(catheter)
        unloaded = self.equilibrium(np.zeros((self.segments, 3)), self.loads(self.max_currents * 0.0, np.zeros(3), 0.0))
        self._stable_sign = unloaded.jacobian().factor().determinant_sign()

    @staticmethod
    def section_stiffness(catheter: Catheter) -> np.ndarray:
        """K = S^-1 C dz of eq. (20): M = K theta / dz, N m^2.

        With I_xy = 0 (the round tube) this is diag(E I_x, E I_y, G J); the
        general form is kept so that a non-symmetric section drops in.
        """
        tube = catheter.tube
        i_x = i_y = tube.second_moment
        i_xy = 0.0
        S = np.array([[i_y, i_xy, 0.0], [i_xy, i_x, 0.0], [0.0, 0.0, 1.0]])
        det = i_x * i_y - i_xy**2
        C = np.diag([tube.youngs_modulus * det, tube.youngs_modulus * det, tube.torsional_stiffness])
        return np.linalg.solve(S, C)

    # -- inputs ---------------------------------------------------------------

    def currents_vector(self, currents: CurrentsLike, enforce_limits: bool = True) -> np.ndarray:
        """Currents (A) in ``coil_names`` order from a name->A mapping (others 0)
        or a sequence; ``ValueError`` naming the coil for an unknown name, a
        non-finite value or (with ``enforce_limits``) a value beyond its limit."""
        n = len(self.coil_names)
        if isinstance(currents, Mapping):
            out = np.zeros(n)
            index = {name: i for i, name in enumerate(self.coil_names)}
            for name, value in currents.items():
                if name not in index:
                    raise ValueError(f"unknown coil {name!r}; coils are {list(self.coil_names)}")
                out[index[name]] = _finite_float(value, f"current of coil {name!r}")
        else:
            out = np.asarray(currents, dtype=float).reshape(-1)
            if out.shape != (n,):
                raise ValueError(f"expected {n} currents in the order {list(self.coil_names)}, got {out.shape[0]}")
            for name, value in zip(self.coil_names, out, strict=True):
                _finite_float(value, f"current of coil {name!r}")
        if enforce_limits:
            over = np.abs(out) > self.max_currents * (1.0 + 1e-12)
            if np.any(over):
                i = int(np.argmax(over))
                raise ValueError(
                    f"current {out[i]:.6g} A of coil {self.coil_names[i]!r} "
                    f"exceeds its limit {self.max_currents[i]:.6g} A"
                )
        return out

    @staticmethod
    def field_vector(field_base: Sequence[float] | np.ndarray) -> np.ndarray:
        """The field (T, base frame) as a finite 3-vector, or ``ValueError``."""
        return finite_vector3(np.asarray(field_base, dtype=float).reshape(-1), "field")

    # -- solving --------------------------------------------------------------

    def equilibrium(self, theta: np.ndarray, loads: Loads, kinematics: Kinematics | None = None) -> Equilibrium:
        return Equilibrium(theta, loads, self.segment_lengths, self.stiffness, self.scheme, kinematics)

    def loads(self, currents: np.ndarray, field_base: np.ndarray, scale: float = 1.0) -> Loads:
        return Loads.build(self.layout, currents, field_base, scale)

    def solve(
        self,
        currents: CurrentsLike,
        field: Sequence[float] | np.ndarray,
        initial: Solution | None = None,
        enforce_limits: bool = True,
    ) -> Solution:
        """Solve for the equilibrium under ``currents`` (A) in ``field`` (T, base frame).

        ``initial`` warm-starts from an earlier solution of this model: a direct
        Newton solve from its angles, and if that does not converge cleanly,
        continuation from its loads to the new ones. Without it, continuation
        from the unloaded straight catheter. Where a load path folds, the
        catheter snaps: the solver relaxes along its motion (:meth:`_relax`),
        and a folded warm path is solved again from rest. A straight
        equilibrium that the loads make unstable is left along its unstable
        mode (:meth:`_leave_unstable_straight`); an unstable equilibrium that
        remains is returned with ``stable=False``. Never raises for valid
        input: a failure is ``converged=False`` with the best iterate and a
        message.
        """
        start = time.perf_counter()
        c1 = self.currents_vector(currents, enforce_limits)
        b1 = self.field_vector(field)
        n = self.segments
        if initial is not None and initial.angles.shape != (n, 3):
            raise ValueError(f"initial has {len(initial.angles)} segments, this model has {n}")

        if initial is None:
            run, iterations, steps, message = self._solve_from_rest(c1, b1, self.max_iterations)
        else:
            run, iterations, steps, message = self._solve_from(initial, c1, b1)
            if not run.converged and iterations < self.max_iterations:
                # The path from the initial state folds: the catheter snaps, to
                # what ramping the currents up from rest reaches.
                cold, more, steps, _ = self._solve_from_rest(c1, b1, self.max_iterations - iterations)
                iterations += more
                if cold.converged:
                    run = cold
                    message = "the load path from the initial state folds (the catheter snaps): solved from rest"
        stable = self._is_stable(run)
        if run.converged and stable and self._may_buckle_straight(run.state):
            run, stable, buckled = self._leave_unstable_straight(run, self.max_iterations - iterations)
            if buckled:
                iterations += run.iterations
                message = "buckled from the straight equilibrium, which is unstable under these loads"
        if run.converged and not stable:
            message = "converged to an unstable equilibrium (past a fold or bifurcation of the load path)"
        state = run.state
        return Solution(
            positions=state.p_base_node,
            rotations=state.R_base_node,
            angles=state.theta,
            converged=run.converged,
            iterations=iterations,
            residual=state.residual_norm,
            solve_time=time.perf_counter() - start,
            currents=c1,
            field=b1,
            message=message,
            stable=stable,
            continuation_steps=steps,
            _factor=run.factor,
            _kinematics=state.kinematics,
        )

    def _solve_from_rest(self, c1: np.ndarray, b1: np.ndarray, budget: int) -> tuple[_Newton, int, int, str]:
        """Continuation from the unloaded straight catheter to ``c1`` in ``b1``."""

        def loads_at(lam: float) -> Loads:
            return self.loads(lam * c1, b1, lam)

        first_step, factor = self._first_step(loads_at(1.0))
        return self._continue(np.zeros((self.segments, 3)), loads_at, budget, factor, first_step)

    def _solve_from(self, initial: Solution, c1: np.ndarray, b1: np.ndarray) -> tuple[_Newton, int, int, str]:
        """Continuation from ``initial``'s equilibrium and loads to ``c1`` in ``b1``."""
        c0, b0 = initial.currents, initial.field

        def loads_at(lam: float) -> Loads:
            return self.loads(c0 + lam * (c1 - c0), b0 + lam * (b1 - b0), 1.0)

        # Half the budget: the rest is for the solve from rest if this path folds.
        budget = max(1, self.max_iterations // 2)
        return self._continue(initial.angles, loads_at, budget, initial._factor, 1.0, initial._kinematics)

    def _may_buckle_straight(self, state: Equilibrium) -> bool:
        """Whether ``state`` is (nearly) straight under loads that could make
        that unstable: a coil moment against the field, or a compressive force.

        There the load path stays straight by symmetry and instabilities come
        in pairs (both bending planes at once), which the determinant's sign
        does not see; :meth:`_leave_unstable_straight` then checks the
        eigenvalues.
        """
        if np.abs(state.theta).sum() > _TINY_TURN:
            return False
        loads = state.loads
        anti_aligned = np.einsum("ka,a->k", state.a_base, loads.field) < 0.0
        compressed = np.einsum("ka,ka->k", state.F_distal, state.R_cut[:, :, 2]) < 0.0
        return bool(anti_aligned.any() or compressed.any())

    def _leave_unstable_straight(self, run: _Newton, budget: int) -> tuple[_Newton, bool, bool]:
        """(run, stable, buckled): if the straight equilibrium of ``run`` has an
        eigenvalue of negative real part, the real catheter leaves it (buckles,
        or a coil flips) at the least imperfection: kick it along that mode and
        follow its motion (:meth:`_relax`) to a stable equilibrium. The
        returned run is the new one when ``buckled``."""
        state = run.state
        eigenvalues, vectors = np.linalg.eig(state.jacobian().dense())
        worst = int(np.argmin(eigenvalues.real))
        if eigenvalues.real[worst] >= 0.0:
            return run, True, False
        mode = vectors[:, worst].real.reshape(-1, 3)
        kick = _KICK * mode / max(float(np.abs(mode).max()), 1e-300)
        relaxed = self._relax(state.theta + kick, state.loads, budget)
        if relaxed.converged and self._is_stable(relaxed) and np.abs(relaxed.state.theta).sum() > _TINY_TURN:
            return relaxed, True, True
        return run, False, False

    def solve_many(
        self,
        currents: np.ndarray,
        field: Sequence[float] | np.ndarray,
        initial: Solution | None = None,
        enforce_limits: bool = True,
    ) -> list[Solution]:
        """Solve a sequence of current vectors (K, n_coils), each warm-started from the last."""
        rows = np.atleast_2d(np.asarray(currents, dtype=float))
        out: list[Solution] = []
        last = initial
        for row in rows:
            sol = self.solve(row, field, initial=last, enforce_limits=enforce_limits)
            out.append(sol)
            if sol.converged:
                last = sol
        return out

    def _is_stable(self, run: _Newton) -> bool:
        """Whether det(J) at the run's end has the unloaded catheter's sign."""
        factor = run.factor or run.state.jacobian().factor()
        return factor.determinant_sign() == self._stable_sign

    def _first_step(self, loads: Loads) -> tuple[float, BandedFactor]:
        """The first load step of a cold solve, from the linear response.

        At the straight catheter the solve is linear: the Newton step is the
        small-deflection beam solution. Its tip turn (the sum of the segment
        angles) says how nonlinear the full load is; the first step is sized to
        turn the tip by about ``_FIRST_TURN`` rad, so a large load is not first
        tried whole and failed. The factorised Jacobian is kept for the chord steps.
        """
        state = self.equilibrium(np.zeros((self.segments, 3)), loads)
        factor = state.jacobian().factor()
        linear = factor.solve(-state.residual.reshape(-1)).reshape(-1, 3)
        turn = float(np.linalg.norm(linear.sum(axis=0)))
        if not np.isfinite(turn) or turn <= _FIRST_TURN:
            return 1.0, factor
        return _FIRST_TURN / turn, factor

    def _continue(
        self,
        theta0: np.ndarray,
        loads_at: Callable[[float], Loads],
        budget: int,
        factor: BandedFactor | None,
        first_step: float = 1.0,
        kinematics: Kinematics | None = None,
    ) -> tuple[_Newton, int, int, str]:
        """Follow the loads from lam = 0 (where ``theta0`` is in equilibrium) to 1.

        Each step is accepted only if Newton converges cleanly (steps that
        contract without damping) to a stable equilibrium (det J keeps its
        sign), which keeps the path on one branch; the step halves on failure
        and grows on success. The first attempt is the
        whole way, or ``first_step``; ``factor`` and ``kinematics`` (of
        ``theta0``) serve that first attempt. Returns (last Newton run,
        iterations, steps, message).
        """
        lam, step, used, steps = 0.0, first_step, 0, 0
        theta, previous = theta0, None  # previous: (lam, theta) for the secant predictor
        while True:
            target = min(1.0, lam + step)
            guess = theta
            if previous is not None:
                guess = theta + (theta - previous[1]) * (target - lam) / (lam - previous[0])
            rtol = self.rtol if target >= 1.0 else max(self.rtol, _PATH_RTOL)
            attempt = self._newton(
                guess, loads_at(target), min(_STEP_ITERATIONS, budget - used), True, factor, rtol, kinematics
            )
            used += attempt.iterations
            factor = kinematics = None  # the secant predictor beats a chord step from the last Jacobian
            if attempt.converged and self._is_stable(attempt):
                steps += 1
                if target >= 1.0:
                    return attempt, used, steps, ""
                previous, theta, lam = (lam, theta), attempt.state.theta, target
                if attempt.iterations <= _STEP_ITERATIONS // 2:
                    step = min(1.0, 2.0 * step)
                continue
            step *= 0.5
            if used >= budget or step < 1e-4:
                break
        # The path folds or bifurcates (the catheter would snap) or the budget ran
        # out: relax from the last equilibrium on the path, at full load.
        final = self._relax(theta, loads_at(1.0), max(1, budget - used))
        used += final.iterations
        if final.converged:
            return final, used, steps, ""
        why = "iteration budget exhausted" if used >= budget else "no convergence past a fold of the load path"
        return (
            final,
            used,
            steps,
            (f"{why}: reached load fraction {lam:.4g}; residual {final.state.residual_norm:.3g} N m"),
        )

    def _relax(self, theta: np.ndarray, loads: Loads, max_iterations: int) -> _Newton:
        """Pseudo-transient continuation: implicit Euler steps of the flow
        ``(K/dz) d(theta)/dt = -residual``, with a time step that follows the
        residual (switched evolution relaxation: it shrinks while the residual
        grows, grows as it falls) and ends in Newton's method. Unlike plain
        Newton it follows the catheter's own motion, so after a fold or off an
        unstable equilibrium it settles on a stable equilibrium.
        """
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging step is caught as non-finite
            return self._relax_steps(theta, loads, max_iterations)

    def _relax_steps(self, theta: np.ndarray, loads: Loads, max_iterations: int) -> _Newton:
        state = self.equilibrium(theta, loads)
        scale = max(loads.moment_scale(self.catheter.tube.length), state.elastic_scale, 1e-300)
        mass = self.stiffness[None, :, :] / self.segment_lengths[:, None, None]
        blocks = state.jacobian()
        # 1 / time step, in units of the elastic stiffness: start well above the
        # load stiffness, so that the first steps are small steps of the flow.
        sigma = 10.0 * max(1.0, float(np.abs(blocks.D).max() / np.abs(mass).max()))
        iteration, factor = 0, None
        while iteration < max_iterations:
            if state.residual_norm <= self.rtol * max(scale, state.elastic_scale):
                return _Newton(state, True, iteration, factor)
            factor = dataclasses.replace(blocks, D=blocks.D + sigma * mass).factor()
            trial = self.equilibrium(state.theta + factor.solve(-state.residual.reshape(-1)).reshape(-1, 3), loads)
            iteration += 1
            if not np.isfinite(trial.residual_norm):
                sigma *= 4.0
                continue
            ratio = trial.residual_norm / max(state.residual_norm, 1e-300)
            sigma = 0.0 if sigma < 1e-8 else sigma * min(max(ratio, 0.2), 1.0)
            state = trial
            blocks = state.jacobian()
        return _Newton(state, False, iteration, factor)

    def _newton(
        self,
        theta: np.ndarray,
        loads: Loads,
        max_iterations: int,
        strict: bool,
        factor: BandedFactor | None,
        rtol: float,
        kinematics: Kinematics | None = None,
    ) -> _Newton:
        """Newton's method on the exact Jacobian.

        A ``factor`` passed in (a warm start's or the last continuation
        step's) serves the first step as a chord step; every later step gets a
        fresh Jacobian. Each accepted step is followed by the simplified step
        with the same factorisation (Deuflhard's monotonicity test): it must be
        at most half the step taken, or too small to matter (``_TINY_TURN``).
        ``strict`` (continuation): a step that fails the test or needs damping
        with a fresh Jacobian fails the run, so the path never jumps to another
        branch. Otherwise a step is damped until the residual falls.
        ``kinematics`` are those of ``theta`` if known. Returns the last
        factorisation, for the next warm start.
        """
        state = self.equilibrium(theta, loads, kinematics)
        scale = max(loads.moment_scale(self.catheter.tube.length), state.elastic_scale, 1e-300)
        fresh, iteration, kept = False, 0, factor
        while True:
            if not np.isfinite(state.residual_norm):
                return _Newton(state, False, iteration, None)
            tolerance = rtol * max(scale, state.elastic_scale)
            if state.residual_norm <= tolerance:
                return _Newton(state, True, iteration, kept)
            if iteration >= max_iterations:
                return _Newton(state, False, iteration, kept)
            if factor is None:
                factor = kept = state.jacobian().factor()
                fresh = True
            step = factor.solve(-state.residual.reshape(-1)).reshape(-1, 3)
            size = float(np.max(np.abs(step)))
            alpha = 1.0
            while np.isfinite(size):
                trial = self.equilibrium(state.theta + alpha * step, loads)
                decreased = np.isfinite(trial.residual_norm) and (
                    trial.residual_norm < (1.0 - 1e-4 * alpha) * state.residual_norm or trial.residual_norm <= tolerance
                )
                if decreased or not fresh or strict or alpha < 1e-6:
                    break
                alpha *= 0.5
            if not (np.isfinite(size) and decreased):
                if fresh:
                    return _Newton(state, False, iteration + 1, None)
                factor = None  # an inherited Jacobian that does not help: refresh it
                continue
            simplified = factor.solve(-trial.residual.reshape(-1))
            small = float(np.max(np.abs(simplified)))
            if strict and fresh and small > 0.5 * alpha * size and small * self.segments > _TINY_TURN:
                return _Newton(state, False, iteration + 1, None)
            iteration += 1
            state, factor, fresh = trial, None, False

    # -- sensitivities --------------------------------------------------------

    def state_of(self, solution: Solution) -> Equilibrium:
        """The equilibrium object of a solution (frames, moments, Jacobians)."""
        return self.equilibrium(solution.angles, self.loads(solution.currents, solution.field))

    def tip_jacobian(self, solution: Solution) -> np.ndarray:
        """d(tip position; tip rotation)/d(currents) at a converged solution, (6, n_coils).

        Implicit differentiation of the equilibrium r(theta, i) = 0:
        d(theta)/d(i) = -(dr/d theta)^-1 dr/di, then the tip's kinematics.
        Rows 0-2 are m/A, rows 3-5 the base-frame rotation in rad/A.
        """
        state = self.state_of(solution)
        dtheta = -state.jacobian().factor().solve(state.current_sensitivity(self.layout.node_moment_per_ampere))
        return state.tip_sensitivity() @ dtheta


def finite_vector3(value: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    """``value`` as a finite 3-vector, or a ``ValueError`` naming ``what``."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be 3 numbers, got {value!r}") from None
    if v.shape != (3,):
        raise ValueError(f"{what} must have 3 components (shape (3,)), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be finite, got {v.tolist()}")
    return v


def _finite_float(value: object, what: str) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {value!r}") from None
    if not np.isfinite(x):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return x
