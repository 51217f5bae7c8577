"""The catheter's motion in water: the quasi-static model's balance with inertia and the
fluid's forces as loads, integrated in time by an implicit Newmark scheme (not in the
paper, whose model is quasi-static; see docs/dynamics.md).

Model. The unknowns are those of :class:`~magcath_ros.model.solver.DeflectionModel`: the
segment angles theta (N, 3) of eq. (20), on the same split, loads and frames. At each
instant the moment balance of eq. (3)-(12), (20), chained from the tip to the clamp,
holds with these loads added to the dead loads (d'Alembert's principle):

* the inertia of each segment's mass at its centre (tube wall, lumen water, a coil
  section's share of its set), ``-m a``; of each point coil set at its node; and of each
  segment's rotary inertia about its centre, the couple ``-(J dw + w x J w)``, J =
  diag(m dz^2 / 12 + (rho I + rho_f I_lumen) dz, the same, rho J_p dz), midpoint frame;
* the displaced water's added mass ``-C_a rho_f (pi D^2 / 4) dz a_n`` on the normal
  acceleration;
* the drag of :class:`~magcath_ros.model.catheter.FluidEnvironment`: Morison's quadratic
  normal drag, a linear viscous normal drag, half of it tangentially, and a quadratic
  tangential skin drag, on the segment's centre velocity relative to still water. With
  ``fluid_density`` 0 there is no fluid: no added mass, lumen water or drag at all;
* the tube's internal damping (not in the paper): a Kelvin-Voigt solid of retardation time
  tau = ``Tube.retardation_time``, whose moment at each cut is K (theta - theta_rest +
  tau theta_dot) / dz, theta_dot the angles' Newmark rate at the step's end
  (:func:`~magcath_ros.model.dyn_kernels.add_internal_damping`). It damps a mode of
  angular frequency omega by omega tau / 2, and overdamps the split's fast modes.

The weight (net of buoyancy for the tube, without it for the coil sets) stays a dead
load at its point, so the tension of a hanging catheter's own weight stiffens it by
itself (its geometric stiffness is the balance's dependence on the lever arms).

Integrator. Newmark's scheme on the Cartesian kinematics of the mass points and
segment frames (:mod:`magcath_ros.model.dyn_kernels`), with gamma = 1/2 + alpha and
beta = (1 + alpha)^2 / 4, ``alpha = numerical_damping`` (default 0.05): implicit and
unconditionally stable for the linearised motion. alpha = 0 is the trapezoidal rule,
which keeps a linear oscillator's energy exactly, but on these Cartesian kinematics tied
to the angles it is only marginally stable and was seen to diverge within seconds on
the swinging catheter: use alpha >= 0.01. alpha > 0 damps a mode of angular frequency
omega by the ratio :func:`numerical_damping_ratio` (about alpha omega dt / 2 for
omega dt << 1; its energy falls by :func:`energy_ratio_per_step` a step) and the high
frequencies strongly, at first order in dt. One step solves the balance at the step's
end for theta by Newton's method on an inverse Jacobian kept from step to step (a
finite-difference Jacobian of the compiled step residual, recomputed only when the
iteration stagnates), so that a step costs a few residuals; all the steps of a call run
compiled. ``q_dot`` and ``q_ddot`` are Newmark's rates of the angles themselves,
which only the internal damping reads: the inertia's and the drag's velocities are the points'.

At rest (``rest``) the state is :meth:`DeflectionModel.solve`'s equilibrium with zero
rates. A step that does not converge, or whose residual is not finite, is taken again
from the last good state in two steps of half its length, each of which is halved again
on failure, at most ``max_halvings`` times (so down to dt / 2^max_halvings, under the
loads at each sub-step's end); the state at the step's end carries ``substeps``. Only a
step that fails at the shortest sub-step is returned with ``converged=False`` and a
message, never as a good state. One instance keeps scratch
arrays: use one per thread.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg

from magcath_ros.model import dyn_kernels as kern
from magcath_ros.model.catheter import FluidEnvironment
from magcath_ros.model.discretisation import node_at, section_shares
from magcath_ros.model.equilibrium import new_frames, segment_frames
from magcath_ros.model.recursion import LoadCase
from magcath_ros.model.sensitivity import current_sensitivity_of
from magcath_ros.model.solver import CurrentsLike, DeflectionModel, Solution

__all__ = [
    "CatheterDynamics",
    "DynamicState",
    "FluidEnvironment",
    "Modes",
    "Trajectory",
    "amplification",
    "energy_ratio_per_step",
    "inertia_of",
    "newmark_parameters",
    "numerical_damping_ratio",
]

DEFAULT_NUMERICAL_DAMPING = 0.05


@dataclass(frozen=True)
class DynamicState:
    """The moving catheter at time ``t`` (s). SI units, base frame.

    ``q`` (N, 3) are the segment angles (rad, as ``Solution.angles``), ``q_dot`` and
    ``q_ddot`` their rates (rad/s, rad/s^2); ``positions`` (N+1, 3) the segment ends
    (m), ``tip`` the last of them, ``tip_velocity`` its velocity (m/s). ``residual`` is
    the largest residual of the step's balance (N m); ``converged`` says whether it met
    the tolerance, and ``message`` why not when it did not."""

    t: float
    q: np.ndarray
    q_dot: np.ndarray
    tip: np.ndarray
    positions: np.ndarray
    converged: bool
    residual: float
    message: str = ""
    q_ddot: np.ndarray | None = None
    tip_velocity: np.ndarray | None = None
    rotations: np.ndarray | None = None  # (N+1, 3, 3) R_base_node
    iterations: int = 0  # the step's Newton iterations
    refreshes: int = 0  # the step's Jacobian refreshes (each costs 3N residuals)
    substeps: int = 1  # the sub-steps the step took (1: it converged whole; more: a failed step halved)
    _motion: np.ndarray | None = field(default=None, compare=False, repr=False)  # kern.motion_view's


@dataclass(frozen=True)
class Modes:
    """Small motions about an equilibrium: ``frequencies`` (Hz, undamped natural, ascending),
    ``damping_ratios`` (1), ``damped_frequencies`` (Hz) and ``shapes`` (count, N, 3), the
    angles' mode shapes, each scaled to a largest component of 1."""

    frequencies: np.ndarray
    damping_ratios: np.ndarray
    shapes: np.ndarray
    damped_frequencies: np.ndarray


@dataclass(frozen=True)
class ModalInputs:
    """The lowest modes about an equilibrium as the currents drive them (beyond the paper).

    Linearised, M q'' + C q' + K q = -B di, with ``B`` = d(residual)/d(currents) (the
    quasi-static balance's, which the dynamic balance adds to). For mode j, with right and
    left eigenvectors phi_j and psi_j of (K, M) (K phi = omega^2 M phi, psi^T K = omega^2
    psi^T M), its coordinate eta_j = ``projection[j]`` q, which the other modes do not enter,
    obeys eta_j'' + omega_j^2 eta_j = ``inputs[j]`` di (damping aside), with
    ``projection[j]`` = psi_j^T M / (psi_j^T M phi_j), ``inputs[j]`` = -psi_j^T B /
    (psi_j^T M phi_j). ``frequencies`` (count,) rad/s (undamped natural), ``projection``
    (count, 3N) 1 per rad, ``inputs`` (count, n_coils) 1 / (A s^2)."""

    frequencies: np.ndarray
    projection: np.ndarray
    inputs: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """States at ``times`` (s): ``tips`` (K, 3) m, ``states``; ``converged`` is False if
    a step failed, and the trajectory then ends at that step (``message`` says why)."""

    times: np.ndarray
    tips: np.ndarray
    states: tuple[DynamicState, ...]
    converged: bool
    message: str = ""


def newmark_parameters(numerical_damping: float) -> tuple[float, float]:
    """(gamma, beta) = (1/2 + alpha, (1 + alpha)^2 / 4) for ``alpha = numerical_damping`` >= 0."""
    alpha = float(numerical_damping)
    if not (np.isfinite(alpha) and 0.0 <= alpha < 0.5):
        raise ValueError(f"numerical_damping must lie in [0, 0.5), got {numerical_damping!r}")
    return 0.5 + alpha, (1.0 + alpha) ** 2 / 4.0


def amplification(omega_dt: float, numerical_damping: float) -> np.ndarray:
    """The 3x3 matrix that maps (x, dt v, dt^2 a) of an undamped oscillator
    x'' + omega^2 x = 0 over one Newmark step, at omega dt = ``omega_dt``."""
    gamma, beta = newmark_parameters(numerical_damping)
    w2 = omega_dt**2
    # x1 (1 + beta w2) = x + v + (1/2 - beta) a   (v = dt v, a = dt^2 a); a1 = -w2 x1
    row_x = np.array([1.0, 1.0, 0.5 - beta]) / (1.0 + beta * w2)
    row_a = -w2 * row_x
    row_v = np.array([0.0, 1.0, 1.0 - gamma]) + gamma * row_a
    return np.array([row_x, row_v, row_a])


def numerical_damping_ratio(omega: float, dt: float, numerical_damping: float = DEFAULT_NUMERICAL_DAMPING) -> float:
    """The damping ratio the scheme adds to an undamped mode of angular frequency ``omega``
    (rad/s) at step ``dt`` (s): with lambda the amplification's oscillating eigenvalue and
    ln lambda = s + i phi, xi = -s / |ln lambda|. A mode's energy falls by |lambda|^2 a step."""
    lam = _oscillating_eigenvalue(omega * dt, numerical_damping)
    log = np.log(lam)
    return float(-log.real / abs(log))


def energy_ratio_per_step(omega: float, dt: float, numerical_damping: float = DEFAULT_NUMERICAL_DAMPING) -> float:
    """|lambda|^2: the factor by which the scheme alone multiplies a mode's energy in one step."""
    return float(abs(_oscillating_eigenvalue(omega * dt, numerical_damping)) ** 2)


def _oscillating_eigenvalue(omega_dt: float, numerical_damping: float) -> complex:
    values = np.linalg.eigvals(amplification(omega_dt, numerical_damping))
    return complex(values[np.argmax(values.imag)])


class CatheterDynamics:
    """The dynamics of ``model``'s catheter (its split, scheme and loads).

    ``environment`` replaces the catheter's own fluid parameters
    (``model.catheter.fluid``); ``numerical_damping`` is Newmark's alpha (see the module
    docstring); ``rtol`` the step residual's tolerance relative to the load case's
    moment scale plus EI/L; ``max_iterations`` bounds one step's Newton iterations;
    ``max_halvings`` how many times a failed step is halved before it is reported failed.
    """

    def __init__(
        self,
        model: DeflectionModel,
        environment: FluidEnvironment | None = None,
        *,
        numerical_damping: float = DEFAULT_NUMERICAL_DAMPING,
        rtol: float = 1e-6,
        max_iterations: int = 40,
        max_halvings: int = 4,
        broyden: bool = False,
    ) -> None:
        if isinstance(max_halvings, bool) or int(max_halvings) != max_halvings or max_halvings < 0:
            raise ValueError(f"max_halvings must be an integer >= 0, got {max_halvings!r}")
        self.model = model
        self.environment = model.catheter.fluid if environment is None else environment
        self.gamma, self.beta = newmark_parameters(numerical_damping)
        self.numerical_damping = float(numerical_damping)
        self.rtol = float(rtol)
        self.max_iterations = int(max_iterations)
        self.max_halvings = int(max_halvings)
        self.broyden = bool(broyden)
        self.inertia = inertia_of(model, self.environment)
        static = model.rod
        # The rod whose dead forces are this step's loads (point_loads writes them).
        self.rod = static._replace(segment_weight=static.segment_weight.copy(), node_weight=static.node_weight.copy())
        n = model.segments
        self._work = kern.new_work(n)
        # The inverse Jacobian kept from step to step, valid while _fresh[0] and for _inverse_dt.
        self._inverse = np.zeros((3 * n, 3 * n))
        self._fresh = np.zeros(1, dtype=np.bool_)
        self._inverse_dt = math.nan
        tube = model.catheter.tube
        self._elastic_scale = tube.bending_stiffness / tube.length

    def with_model(self, model: DeflectionModel) -> CatheterDynamics:
        """The same integrator (fluid, numerical damping, tolerances) for another model of the catheter
        (an online calibration's)."""
        return CatheterDynamics(model, self.environment, numerical_damping=self.numerical_damping, rtol=self.rtol,
                                max_iterations=self.max_iterations, max_halvings=self.max_halvings,
                                broyden=self.broyden)  # fmt: skip

    # -- inputs ---------------------------------------------------------------

    def loads(self, currents: CurrentsLike, field_base: Sequence[float] | np.ndarray) -> LoadCase:
        """The load case of ``currents`` and ``field_base``, validated as ``DeflectionModel.solve`` does."""
        return LoadCase(self.model.currents_vector(currents), self.model.field_vector(field_base), 1.0)

    # -- states ---------------------------------------------------------------

    def rest(self, currents: CurrentsLike, field_base: Sequence[float] | np.ndarray) -> DynamicState:
        """The static equilibrium of ``DeflectionModel.solve`` under these loads, at rest, t = 0."""
        solution = self.model.solve(currents, field_base)
        return self.at_rest(solution.angles, t=0.0, converged=solution.converged, residual=solution.residual,
                            message=solution.message)  # fmt: skip

    def at_rest(
        self, q: np.ndarray, t: float = 0.0, converged: bool = True, residual: float = 0.0, message: str = ""
    ) -> DynamicState:
        """The catheter at angles ``q`` (N, 3), not moving (e.g. released from a deflection)."""
        q = np.array(q, dtype=float).reshape(self.model.segments, 3)
        frames = new_frames(self.model.segments)
        segment_frames(q, self.model.segment_lengths, frames)
        flat = np.zeros(kern.motion_size(self.model.segments))
        kern.motion_at_rest(frames, kern.motion_view(flat, self.model.segments))
        zero = np.zeros_like(q)
        return DynamicState(
            t=float(t), q=q, q_dot=zero, tip=frames.p_base_node[-1].copy(), positions=frames.p_base_node.copy(),
            converged=converged, residual=float(residual), message=message, q_ddot=zero.copy(),
            tip_velocity=np.zeros(3), rotations=frames.R_base_node.copy(), _motion=flat,
        )  # fmt: skip

    def load_kernels(
        self, state: DynamicState, currents: CurrentsLike, field_base: Sequence[float] | np.ndarray, dt: float
    ) -> None:
        """Load (or on a first run compile) the stepping kernels now, with one step from
        ``state`` that is thrown away, so that the first real step is as fast as the next."""
        self.step(state, currents, field_base, dt)
        self._fresh[0] = False

    def step(
        self, state: DynamicState, currents: CurrentsLike, field_base: Sequence[float] | np.ndarray, dt: float
    ) -> DynamicState:
        """One implicit Newmark step of ``dt`` (s) from ``state`` under the loads at its end
        (halved on failure, module docstring)."""
        return self.simulate(state, currents, field_base, state.t + dt, dt).states[-1]

    def simulate(
        self,
        state: DynamicState,
        currents_of_t: Callable[[float], CurrentsLike] | CurrentsLike,
        field_base: Sequence[float] | np.ndarray,
        t_end: float,
        dt: float,
    ) -> Trajectory:
        """Steps of ``dt`` from ``state`` to ``t_end`` (s), the last one shortened to land on it,
        under ``currents_of_t`` at each step's end: a function of t (s) or constant currents."""
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        _check_start(state)
        span = float(t_end) - state.t
        whole = max(0, math.floor(span / dt * (1.0 + 1e-12)))
        rest = span - whole * dt
        steps = [(dt, whole)] + ([(rest, 1)] if rest > 1e-9 * dt else [])
        states = [state]
        for h, count in steps:
            start, done = states[-1].t, 0
            while done < count and states[-1].converged:
                times = start + h * np.arange(done + 1, count + 1)
                chunk = self._advance(states[-1], [self._currents(currents_of_t, t) for t in times], field_base, h)
                done += len(chunk)
                states += chunk
                if not states[-1].converged and self.max_halvings > 0:  # take the failed step again in halves
                    failed = states.pop()
                    states.append(self._halved(states[-1], currents_of_t, field_base, failed.t, h, self.max_halvings))
            if not states[-1].converged:
                break
        last = states[-1]
        return Trajectory(
            times=np.array([s.t for s in states]), tips=np.array([s.tip for s in states]), states=tuple(states),
            converged=last.converged, message=last.message,
        )  # fmt: skip

    def _currents(self, currents_of_t: Callable[[float], CurrentsLike] | CurrentsLike, t: float) -> np.ndarray:
        return self.model.currents_vector(currents_of_t(t) if callable(currents_of_t) else currents_of_t)

    def _halved(
        self,
        state: DynamicState,
        currents_of_t: Callable[[float], CurrentsLike] | CurrentsLike,
        field_base: Sequence[float] | np.ndarray,
        t_end: float,
        h: float,
        halvings: int,
    ) -> DynamicState:
        """The state at ``t_end`` = ``state.t + h`` after a step of ``h`` failed: two of ``h / 2``,
        each halved again on failure, ``halvings`` times at most; failed (and why) if one still fails."""
        if halvings == 0:  # the same sub-step once more: not a repeat, it starts from the step Jacobian
            # that the failed attempt left, and it can converge (the observer's late-jump test needs it)
            return self._advance(state, [self._currents(currents_of_t, t_end)], field_base, h)[-1]
        middle = state.t + h / 2.0
        parts, now = 0, state
        for end in (middle, t_end):
            new = self._advance(now, [self._currents(currents_of_t, end)], field_base, end - now.t)[-1]
            if not new.converged:
                new = self._halved(now, currents_of_t, field_base, end, end - now.t, halvings - 1)
            if not new.converged:
                if halvings == self.max_halvings:
                    why = f"the step to t = {t_end:.6g} s failed, also halved {halvings} times: {new.message}"
                    new = replace(new, t=float(t_end), message=why)
                return new
            parts += new.substeps
            now = new
        return replace(now, t=float(t_end), substeps=parts)

    def _advance(
        self, state: DynamicState, currents: list[np.ndarray], field_base: Sequence[float] | np.ndarray, dt: float
    ) -> list[DynamicState]:
        """The states after each of ``len(currents)`` steps of ``dt`` (:func:`dyn_kernels.advance`),
        ending at the first that fails (``converged=False``, the last good shape, and why)."""
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        _check_start(state)
        b = self.model.field_vector(field_base)
        count, n = len(currents), self.model.segments
        motions = np.empty((count + 1, kern.motion_size(n)))
        motions[0] = state._motion
        q, q_dot, q_ddot = (np.empty((count, n, 3)) for _ in range(3))
        positions, rotations = np.empty((count, n + 1, 3)), np.empty((count, n + 1, 3, 3))
        residuals, iterations, refreshes = np.empty(count), np.zeros(count, dtype=np.int64), np.zeros(count, np.int64)
        if self._inverse_dt != dt:
            self._fresh[0] = False
        self._inverse_dt = dt
        done = kern.advance(
            state.q, state.q_dot, state.q_ddot, motions, self.rod, self.model.rod, self.inertia, self.gamma,
            self.beta, float(dt), np.ascontiguousarray(currents, dtype=float).reshape(count, -1), b, self._work,
            self._inverse, self._fresh, self.rtol, self._elastic_scale, self.max_iterations, self.broyden, q, q_dot,
            q_ddot,
            positions, rotations, residuals, iterations, refreshes,
        )  # fmt: skip
        out = [
            DynamicState(
                t=state.t + (j + 1) * dt,
                q=q[j],
                q_dot=q_dot[j],
                tip=positions[j, -1],
                positions=positions[j],
                converged=True,
                residual=float(residuals[j]),
                q_ddot=q_ddot[j],
                iterations=int(iterations[j]),
                refreshes=int(refreshes[j]),
                tip_velocity=kern.motion_view(motions[j + 1], n).v_node[-1],
                rotations=rotations[j],
                _motion=motions[j + 1],
            )
            for j in range(done)
        ]
        if done < count:
            last = out[-1] if out else state
            t = state.t + (done + 1) * dt
            worst = residuals[done]
            why = (
                "has a residual that is not finite"
                if not np.isfinite(worst)
                else f"did not converge: residual {worst:.3g} N m after {iterations[done]} iterations"
            )
            out.append(_failed(last, t, float(worst), f"the step to t = {t:.6g} s {why}"))
        return out

    # -- linearisation ----------------------------------------------------------

    def matrices(self, q: np.ndarray, loads: LoadCase) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, C, M), each (3N, 3N): the residual's derivatives in the angles, their rates and
        their accelerations about ``q`` at rest (central differences of the compiled residual);
        C holds the drag's and the tube's internal damping."""
        n = self.model.segments
        q = np.array(q, dtype=float).reshape(n, 3)
        work = self._work

        def residual(
            theta: np.ndarray,
            velocity: np.ndarray | None = None,
            scale: float = 0.0,
            theta_rate: float | np.ndarray = 0.0,
        ) -> np.ndarray:
            segment_frames(theta, self.model.segment_lengths, work.frames)
            kern.motion_at_rest(work.frames, work.motion)
            work.theta_rate[:, :] = theta_rate
            if velocity is not None:
                rates = velocity
                for target, source in zip(
                    (work.motion.a_mid, work.motion.a_node, work.motion.dw_mid) if scale == 0.0
                    else (work.motion.v_mid, work.motion.v_node, work.motion.w_mid),
                    rates, strict=True,
                ):  # fmt: skip
                    target[:, :] = source
            kern.loads_residual(theta, self.rod, loads, self.inertia, work)
            return work.balance.residual.reshape(-1).copy()

        h = 1e-6
        K = np.empty((3 * n, 3 * n))
        C = np.empty((3 * n, 3 * n))
        M = np.empty((3 * n, 3 * n))
        base = residual(q)
        for column in range(3 * n):
            step = np.zeros(3 * n)
            step[column] = h
            plus, minus = q + step.reshape(n, 3), q - step.reshape(n, 3)
            K[:, column] = (residual(plus) - residual(minus)) / (2.0 * h)
            rates = self._rates(plus, minus, h)
            M[:, column] = residual(q, rates) - base
            eps = 1e-6
            moving = tuple(eps * r for r in rates)
            C[:, column] = (residual(q, moving, scale=1.0, theta_rate=eps / h * step.reshape(n, 3)) - base) / eps
        return K, C, M

    def _rates(self, plus: np.ndarray, minus: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The points' and frames' rates per unit rate of one angle: (d p_mid, d p_node, d w_mid)."""
        n = self.model.segments
        a, b = new_frames(n), new_frames(n)
        segment_frames(plus, self.model.segment_lengths, a)
        segment_frames(minus, self.model.segment_lengths, b)
        mid = (a.p_base_mid - b.p_base_mid) / (2.0 * h)
        node = (a.p_base_node - b.p_base_node) / (2.0 * h)
        # The angular rate in the midpoint frame: vee(R^T dR), R at the centre of the two.
        R_mid = 0.5 * (a.R_base_mid + b.R_base_mid)
        dR = (a.R_base_mid - b.R_base_mid) / (2.0 * h)
        W = np.einsum("kji,kjl->kil", R_mid, dR)
        spin = np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], axis=1) / 2.0
        return mid, node, spin

    def modes(
        self, currents: CurrentsLike, field_base: Sequence[float] | np.ndarray, count: int = 2, shapes: bool = True
    ) -> Modes:
        """The ``count`` lowest modes of small motions about ``DeflectionModel.solve``'s
        equilibrium under these loads: eig of (K, C, M) of :meth:`matrices` in first-order form.

        ``shapes`` False gives the frequencies and damping ratios only (``shapes`` empty), from the
        eigenvalues of the same first-order form with ``M`` solved for, ``[[0, I], [-M^-1 K, -M^-1 C]]``:
        the same spectrum (to rounding, as ``M`` is well conditioned), at about half the cost."""
        solution = self.model.solve(currents, field_base)
        if not solution.converged:
            raise ValueError(f"no equilibrium to linearise about: {solution.message}")
        K, C, M = self.matrices(solution.angles, self.loads(currents, field_base))
        size = len(K)
        identity, zero = np.eye(size), np.zeros((size, size))
        if shapes:
            A = np.block([[zero, identity], [-K, -C]])
            B = np.block([[identity, zero], [zero, M]])
            values, vectors = scipy.linalg.eig(A, B)
        else:
            stiffness_damping = scipy.linalg.solve(M, np.hstack([K, C]))
            A = np.block([[zero, identity], [-stiffness_damping[:, :size], -stiffness_damping[:, size:]]])
            values, vectors = scipy.linalg.eigvals(A), None
        finite = np.flatnonzero(np.isfinite(values) & (values.imag > 0.0))
        order = finite[np.argsort(np.abs(values[finite]))[:count]]
        values = values[order]
        mode_shapes = np.zeros((0, self.model.segments, 3))
        if vectors is not None:
            mode_shapes = np.array([_real_shape(column) for column in vectors[:size, order].T])
        natural = np.abs(values)
        return Modes(
            frequencies=natural / (2.0 * np.pi), damping_ratios=-values.real / natural,
            shapes=mode_shapes, damped_frequencies=values.imag / (2.0 * np.pi),
        )  # fmt: skip

    def modal_inputs(self, solution: Solution, count: int = 2) -> ModalInputs:
        """:class:`ModalInputs` of the ``count`` lowest modes with real frequencies about the
        equilibrium ``solution`` (of this model: its angles, currents and field); ``ValueError``
        if it did not converge or has fewer such modes."""
        if not solution.converged:
            raise ValueError(f"no equilibrium to linearise about: {solution.message}")
        loads = LoadCase(solution.currents, solution.field, 1.0)
        K, _, M = self.matrices(solution.angles, loads)
        values, left, right = scipy.linalg.eig(K, M, left=True, right=True)
        real = np.flatnonzero(
            np.isfinite(values) & (values.real > 0.0) & (np.abs(values.imag) <= 1e-9 * np.abs(values.real))
        )
        order = real[np.argsort(values.real[real])][:count]
        if len(order) < count:
            raise ValueError(f"{len(order)} modes with a real frequency about this equilibrium, {count} asked for")
        B = current_sensitivity_of(self.model.rod, solution.angles, loads).reshape(len(K), -1)
        projection, inputs = [], []
        for j in order:
            phi, psi = right[:, j].real, left[:, j].real
            scale = float(psi @ M @ phi)
            projection.append(psi @ M / scale)
            inputs.append(-(psi @ B) / scale)
        return ModalInputs(np.sqrt(values.real[order]), np.array(projection), np.array(inputs))

    # -- energy -----------------------------------------------------------------

    def energy(self, state: DynamicState, currents: CurrentsLike, field_base: Sequence[float] | np.ndarray) -> float:
        """The state's total mechanical energy, J: kinetic (masses, added mass on the normal
        velocity, rotary inertia), elastic, and the potential of the dead loads and of the
        coils' moments in the field (-mu . B). Drag and the scheme only take from it."""
        if state._motion is None:
            raise ValueError("state carries no kinematics")
        inertia, motion, rod = self.inertia, kern.motion_view(state._motion, self.model.segments), self.model.rod
        loads = self.loads(currents, field_base)
        axis = motion.R_base_mid[:, :, 2]
        v_normal = motion.v_mid - np.sum(motion.v_mid * axis, axis=1)[:, None] * axis
        kinetic = 0.5 * (
            np.sum(inertia.segment_mass * np.sum(motion.v_mid**2, axis=1))
            + np.sum(inertia.segment_added_mass * np.sum(v_normal**2, axis=1))
            + np.sum(inertia.node_mass * np.sum(motion.v_node**2, axis=1))
            + np.sum(inertia.segment_rotary * motion.w_mid**2)
        )
        bent = state.q - rod.rest_angles
        elastic = 0.5 * np.sum(np.einsum("ki,kij,kj->k", bent, rod.stiffness, bent) / rod.segment_lengths)
        frames = new_frames(self.model.segments)
        segment_frames(state.q, self.model.segment_lengths, frames)
        dead = -np.sum(rod.segment_weight * frames.p_base_mid) - np.sum(rod.node_weight * frames.p_base_node)
        dead -= rod.tip_force @ frames.p_base_node[-1]
        node_mu = np.einsum("nij,njc,c->ni", frames.R_base_node, rod.node_moment_per_ampere, loads.currents)
        segment_mu = np.einsum("kij,kjc,c->ki", frames.R_base_mid, rod.segment_moment_per_ampere, loads.currents)
        magnetic = -(node_mu.sum(axis=0) + segment_mu.sum(axis=0)) @ loads.field
        return float(kinetic + elastic + dead + magnetic)


def _real_shape(column: np.ndarray) -> np.ndarray:
    """A complex mode's angles (N, 3), turned to its largest entry's phase, real, scaled to a largest entry of 1."""
    real = (column * np.exp(-1j * np.angle(column[np.argmax(np.abs(column))]))).real
    return (real / np.max(np.abs(real))).reshape(-1, 3)


def _check_start(state: DynamicState) -> None:
    """``ValueError`` unless ``state`` is a good state to step from."""
    if not state.converged:
        raise ValueError(f"state at t = {state.t:.6g} s did not converge ({state.message}): start from rest()")
    if state._motion is None:
        raise ValueError(f"state at t = {state.t:.6g} s carries no kinematics: start from rest() or at_rest()")


def _failed(state: DynamicState, t: float, residual: float, message: str) -> DynamicState:
    """An unconverged step: the last good shape, marked as not converged, with why."""
    return DynamicState(
        t=t, q=state.q, q_dot=state.q_dot, tip=state.tip, positions=state.positions, converged=False,
        residual=residual, message=message, q_ddot=state.q_ddot, tip_velocity=state.tip_velocity,
        rotations=state.rotations, _motion=None,
    )  # fmt: skip


def inertia_of(model: DeflectionModel, environment: FluidEnvironment) -> kern.Inertia:
    """The masses, rotary inertias and drag constants of ``model``'s split (SI)."""
    catheter, tube = model.catheter, model.catheter.tube
    dz = np.asarray(model.segment_lengths, dtype=float)
    arc = model.arc_lengths
    rho_f = catheter.fluid_density
    inner_area = math.pi / 4.0 * tube.inner_diameter**2
    outer_area = math.pi / 4.0 * tube.outer_diameter**2
    per_length = tube.density * tube.wall_area + rho_f * inner_area  # kg/m, moves with the tube
    segment_mass = per_length * dz
    node_mass = np.zeros(len(arc))
    for coil_set in catheter.coil_sets:
        if coil_set.length > 0.0:
            segment_mass = segment_mass + coil_set.mass * section_shares(coil_set.start, coil_set.position, arc)
        else:
            node_mass[node_at(arc, coil_set.position, tube.length, coil_set.name)] += coil_set.mass
    node_mass[0] = 0.0  # the clamp holds it
    added = environment.added_mass_coefficient * rho_f * outer_area * dz
    inner_second_moment = math.pi / 64.0 * tube.inner_diameter**4
    bending = (segment_mass + added) * dz**2 / 12.0 + (tube.density * tube.second_moment
                                                      + rho_f * inner_second_moment) * dz  # fmt: skip
    axial = tube.density * tube.polar_moment * dz
    fluid = rho_f > 0.0
    D = tube.outer_diameter
    return kern.Inertia(
        segment_mass=np.ascontiguousarray(segment_mass),
        segment_added_mass=np.ascontiguousarray(added),
        node_mass=node_mass,
        segment_rotary=np.ascontiguousarray(np.stack([bending, bending, axial], axis=1)),
        quadratic_normal=0.5 * rho_f * environment.normal_drag_coefficient * D * dz,
        linear_normal=(environment.viscous_drag_coefficient * environment.fluid_viscosity * dz) * fluid,
        quadratic_tangential=0.5 * rho_f * environment.tangential_drag_coefficient * math.pi * D * dz,
        linear_tangential=(0.5 * environment.viscous_drag_coefficient * environment.fluid_viscosity * dz) * fluid,
        segment_weight=np.ascontiguousarray(model.rod.segment_weight, dtype=float),
        node_weight=np.ascontiguousarray(model.rod.node_weight, dtype=float),
        retardation_time=np.full(len(dz), tube.retardation_time),
    )
