"""The dynamic model's compiled kernels: inertia, added mass and drag as loads in the
static model's tip-to-base balance, and one implicit Newmark step on them.

The physics of the balance is :func:`magcath_ros.model.equilibrium.balance` (eq.
(3)-(12), (20)), called unchanged on a :class:`~magcath_ros.model.recursion.Rod` whose
dead forces (``segment_weight``, ``node_weight``) are this step's buffers: each holds
the static weight plus the segment's or coil set's d'Alembert force and the fluid's
force (:func:`point_loads`). The d'Alembert couples of the segments' rotary inertia
are the one load the static rod has no slot for; :func:`add_couples` adds their
moment about each cut to the residual, with the cut's share and frame of
:mod:`magcath_ros.model.recursion`. The tube's internal damping adds to each cut's
elastic moment (:func:`add_internal_damping`). See :mod:`magcath_ros.model.dynamics` for
the model.

Kinematics (:class:`Motion`) are Cartesian, base frame: the position, velocity and
acceleration of each segment's centre (its arc midpoint, where Delta W acts) and of
each node (where point coil sets sit), and each segment's midpoint frame with its
angular velocity and acceleration in that frame. Newmark's relations (:func:`newmark`)
give a step's velocities and accelerations from the positions and frames that the
angles theta at the step's end place, so that the step's unknowns are the angles alone.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from magcath_ros.model import linalg3 as la
from magcath_ros.model.equilibrium import Balance, balance, moment_scale, segment_frames
from magcath_ros.model.recursion import Frames, LoadCase, Rod, cut_frame, cut_share


class Inertia(NamedTuple):
    """The discretised catheter's inertia, fluid and internal-damping constants (SI), per segment or node.

    The translational masses act at the segment centres and nodes; ``segment_rotary``
    holds the principal moments of inertia of each segment about its centre in its
    midpoint frame (x, y bending, z the axis); the drag constants are per segment,
    already times its length."""

    segment_mass: np.ndarray  # (N,) kg: tube, lumen water, coil sections
    segment_added_mass: np.ndarray  # (N,) kg: the displaced water's, on normal accelerations
    node_mass: np.ndarray  # (N+1,) kg: point coil sets
    segment_rotary: np.ndarray  # (N, 3) kg m^2
    quadratic_normal: np.ndarray  # (N,) kg/m: 1/2 rho C_d D dz
    linear_normal: np.ndarray  # (N,) N s/m: C_v mu dz
    quadratic_tangential: np.ndarray  # (N,) kg/m: 1/2 rho C_t pi D dz
    linear_tangential: np.ndarray  # (N,) N s/m: C_v mu dz / 2
    segment_weight: np.ndarray  # (N, 3) N: the static rod's Delta W
    node_weight: np.ndarray  # (N+1, 3) N: the static rod's W^p
    retardation_time: np.ndarray  # (N,) s: the tube's Kelvin-Voigt damping (:func:`add_internal_damping`)


class Motion(NamedTuple):
    """Cartesian kinematics of the mass points and segment frames (base frame, SI;
    angular rates in each segment's midpoint frame)."""

    p_mid: np.ndarray  # (N, 3) m
    v_mid: np.ndarray  # (N, 3) m/s
    a_mid: np.ndarray  # (N, 3) m/s^2
    p_node: np.ndarray  # (N+1, 3) m
    v_node: np.ndarray  # (N+1, 3) m/s
    a_node: np.ndarray  # (N+1, 3) m/s^2
    R_base_mid: np.ndarray  # (N, 3, 3)
    w_mid: np.ndarray  # (N, 3) rad/s, midpoint frame
    dw_mid: np.ndarray  # (N, 3) rad/s^2, midpoint frame


class Scheme(NamedTuple):
    """Newmark's parameters and the step: gamma, beta (1), dt (s)."""

    gamma: float
    beta: float
    dt: float


def motion_size(n: int) -> int:
    """The length of the flat array that holds a :class:`Motion` of ``n`` segments."""
    return 33 * n + 9


@njit(cache=True)
def motion_view(flat: np.ndarray, n: int) -> Motion:
    """The :class:`Motion` of ``n`` segments whose arrays are views of ``flat``
    (:func:`motion_size`), so that a state's kinematics are one array to copy or store."""
    a, b, c = 3 * n, 3 * (n + 1), 9 * n
    o = np.cumsum(np.array([0, a, a, a, b, b, b, c, a, a]))
    return Motion(
        flat[o[0] : o[1]].reshape(n, 3), flat[o[1] : o[2]].reshape(n, 3), flat[o[2] : o[3]].reshape(n, 3),
        flat[o[3] : o[4]].reshape(n + 1, 3), flat[o[4] : o[5]].reshape(n + 1, 3), flat[o[5] : o[6]].reshape(n + 1, 3),
        flat[o[6] : o[7]].reshape(n, 3, 3), flat[o[7] : o[8]].reshape(n, 3), flat[o[8] : o[9]].reshape(n, 3),
    )  # fmt: skip


@njit(cache=True)
def new_motion(n: int) -> Motion:
    return motion_view(np.zeros(33 * n + 9), n)


@njit(cache=True)
def motion_at_rest(frames: Frames, out: Motion) -> None:
    """The kinematics of the frames at rest: positions and frames, zero rates."""
    out.p_mid[:, :] = frames.p_base_mid
    out.p_node[:, :] = frames.p_base_node
    out.R_base_mid[:, :, :] = frames.R_base_mid
    for rates in (out.v_mid, out.a_mid, out.v_node, out.a_node, out.w_mid, out.dw_mid):
        rates[:, :] = 0.0


@njit(cache=True, inline="always")
def _rotation_log(R_a: np.ndarray, R_b: np.ndarray, out: np.ndarray) -> None:
    """out = log(R_a^T R_b), the rotation vector of R_b in frame R_a, rad (|angle| < pi)."""
    # The skew part and the trace of D = R_a^T R_b, without forming D.
    d01 = d10 = d02 = d20 = d12 = d21 = trace = 0.0
    for i in range(3):
        trace += R_a[i, 0] * R_b[i, 0] + R_a[i, 1] * R_b[i, 1] + R_a[i, 2] * R_b[i, 2]
        d01 += R_a[i, 0] * R_b[i, 1]
        d10 += R_a[i, 1] * R_b[i, 0]
        d02 += R_a[i, 0] * R_b[i, 2]
        d20 += R_a[i, 2] * R_b[i, 0]
        d12 += R_a[i, 1] * R_b[i, 2]
        d21 += R_a[i, 2] * R_b[i, 1]
    s0, s1, s2 = 0.5 * (d21 - d12), 0.5 * (d02 - d20), 0.5 * (d10 - d01)
    sin = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    angle = math.atan2(sin, 0.5 * (trace - 1.0))
    factor = 1.0 + angle * angle / 6.0 if sin < 1e-6 else angle / sin
    out[0], out[1], out[2] = factor * s0, factor * s1, factor * s2


@njit(cache=True, inline="always")
def _newmark_point(
    p: np.ndarray, p_old: np.ndarray, v_old: np.ndarray, a_old: np.ndarray, scheme: Scheme,
    v: np.ndarray, a: np.ndarray,
) -> None:  # fmt: skip
    """Newmark's a_{n+1} = (p_{n+1} - p_n - dt v_n - dt^2 (1/2 - beta) a_n) / (beta dt^2) and
    v_{n+1} = v_n + dt ((1 - gamma) a_n + gamma a_{n+1}), for one point (or rotation vector,
    with ``p - p_old`` the increment)."""
    dt, beta, gamma = scheme.dt, scheme.beta, scheme.gamma
    for i in range(3):
        a[i] = (p[i] - p_old[i] - dt * v_old[i] - dt * dt * (0.5 - beta) * a_old[i]) / (beta * dt * dt)
        v[i] = v_old[i] + dt * ((1.0 - gamma) * a_old[i] + gamma * a[i])


@njit(cache=True)
def newmark(frames: Frames, old: Motion, scheme: Scheme, new: Motion) -> None:
    """The kinematics at the step's end from its frames (``new``), by Newmark from ``old``.

    Each segment frame's angular increment is log(R_n^T R_{n+1}) in the midpoint frame;
    its rates follow Newmark's relations in that frame (the body-frame update of Simo and
    Vu-Quoc, 1988, without transporting the old rates between the two frames)."""
    zero = np.zeros(3)
    increment = np.empty(3)
    new.p_mid[:, :] = frames.p_base_mid
    new.p_node[:, :] = frames.p_base_node
    new.R_base_mid[:, :, :] = frames.R_base_mid
    for k in range(len(frames.p_base_mid)):
        _newmark_point(new.p_mid[k], old.p_mid[k], old.v_mid[k], old.a_mid[k], scheme, new.v_mid[k], new.a_mid[k])
        _rotation_log(old.R_base_mid[k], new.R_base_mid[k], increment)
        _newmark_point(increment, zero, old.w_mid[k], old.dw_mid[k], scheme, new.w_mid[k], new.dw_mid[k])
    for n in range(len(frames.p_base_node)):
        _newmark_point(new.p_node[n], old.p_node[n], old.v_node[n], old.a_node[n], scheme, new.v_node[n],
                       new.a_node[n])  # fmt: skip


@njit(cache=True)
def point_loads(inertia: Inertia, motion: Motion, rod: Rod, couples: np.ndarray) -> None:
    """The dead forces of ``rod`` (its ``segment_weight`` and ``node_weight`` buffers):
    the static weights, the d'Alembert forces -m a - m_added a_n and the fluid's drag; and the
    segments' d'Alembert couples -(I dw + w x I w) into ``couples`` (N, 3), base frame.

    Drag on segment k, with t its midpoint frame's axis and v = v_n + v_t:
    -(q_n |v_n| + l_n) v_n - (q_t |v_t| + l_t) v_t (:class:`Inertia`)."""
    body = np.empty(3)
    for k in range(len(inertia.segment_mass)):
        v, a, R = motion.v_mid[k], motion.a_mid[k], motion.R_base_mid[k]
        along = v[0] * R[0, 2] + v[1] * R[1, 2] + v[2] * R[2, 2]
        normal2 = 0.0
        for i in range(3):
            normal2 += (v[i] - along * R[i, 2]) ** 2
        c_n = inertia.quadratic_normal[k] * math.sqrt(normal2) + inertia.linear_normal[k]
        c_t = inertia.quadratic_tangential[k] * abs(along) + inertia.linear_tangential[k]
        m, m_added = inertia.segment_mass[k], inertia.segment_added_mass[k]
        a_along = a[0] * R[0, 2] + a[1] * R[1, 2] + a[2] * R[2, 2]
        for i in range(3):
            v_t = along * R[i, 2]
            a_n = a[i] - a_along * R[i, 2]
            rod.segment_weight[k, i] = (
                inertia.segment_weight[k, i] - m * a[i] - m_added * a_n - c_n * (v[i] - v_t) - c_t * v_t
            )
        w, dw, J = motion.w_mid[k], motion.dw_mid[k], inertia.segment_rotary[k]
        # body = -(J dw + w x J w), then into the base frame
        body[0] = -(J[0] * dw[0] + w[1] * J[2] * w[2] - w[2] * J[1] * w[1])
        body[1] = -(J[1] * dw[1] + w[2] * J[0] * w[0] - w[0] * J[2] * w[2])
        body[2] = -(J[2] * dw[2] + w[0] * J[1] * w[1] - w[1] * J[0] * w[0])
        la.matvec(R, body, couples[k])
    for n in range(len(inertia.node_mass)):
        m = inertia.node_mass[n]
        for i in range(3):
            rod.node_weight[n, i] = inertia.node_weight[n, i] - m * motion.a_node[n, i]


@njit(cache=True)
def add_couples(rod: Rod, frames: Frames, couples: np.ndarray, residual: np.ndarray) -> None:
    """The couples' part of eq. (20)'s residual: a couple is a free vector, so the moment
    about segment k's cut of those distal of it is the sum of the distal segments' couples
    and the cut's share of segment k's own (:func:`recursion.cut_share`)."""
    share = cut_share(rod)
    distal = np.zeros(3)
    moment = np.empty(3)
    in_cut = np.empty(3)
    for k in range(len(couples) - 1, -1, -1):
        for i in range(3):
            moment[i] = distal[i] + share * couples[k, i]
        la.matTvec(cut_frame(rod, frames, k), moment, in_cut)
        for i in range(3):
            residual[k, i] -= in_cut[i]
            distal[i] += couples[k, i]


@njit(cache=True)
def add_internal_damping(rod: Rod, inertia: Inertia, theta_rate: np.ndarray, residual: np.ndarray) -> None:
    """The tube's internal damping in eq. (20)'s residual (not in the paper): a Kelvin-Voigt
    solid, whose moment at each cut is K (theta - theta_rest + tau theta_dot) / dz, tau the
    segment's ``retardation_time``. It damps a mode of angular frequency omega with a
    damping ratio of omega tau / 2 (loss factor omega tau), so it hardly touches the first
    bending mode and overdamps the split's fast modes of short segments."""
    for k in range(len(theta_rate)):
        tau, K, dz = inertia.retardation_time[k], rod.stiffness[k], rod.segment_lengths[k]
        if tau == 0.0:
            continue
        for i in range(3):
            residual[k, i] += (
                tau * (K[i, 0] * theta_rate[k, 0] + K[i, 1] * theta_rate[k, 1] + K[i, 2] * theta_rate[k, 2]) / dz
            )


class Work(NamedTuple):
    """A step's scratch (one allocation per stepper): frames, balance, couples, kinematics,
    and the angles' Newmark state at the step's start with their rate at its end."""

    frames: Frames
    balance: Balance  # its residual is the step's, couples included
    couples: np.ndarray  # (N, 3) N m, base frame
    motion: Motion  # the step's end
    angles_start: np.ndarray  # (3, N, 3): q (rad), q_dot (rad/s), q_ddot (rad/s^2) at the step's start
    theta_rate: np.ndarray  # (N, 3) rad/s: q_dot at the step's end
    theta_acceleration: np.ndarray  # (N, 3) rad/s^2: q_ddot at the step's end


@njit(cache=True)
def new_work(n: int) -> Work:
    frames = Frames(np.empty((n + 1, 3, 3)), np.empty((n + 1, 3)), np.empty((n, 3, 3)), np.empty((n, 3)))
    return Work(
        frames, Balance(np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))), np.empty((n, 3)), new_motion(n),
        np.zeros((3, n, 3)), np.zeros((n, 3)), np.zeros((n, 3)),
    )  # fmt: skip


@njit(cache=True)
def loads_residual(theta: np.ndarray, rod: Rod, loads: LoadCase, inertia: Inertia, work: Work) -> float:
    """Eq. (20)'s residual at ``theta`` with the frames, ``work.motion`` and ``work.theta_rate``
    already set: the static balance on the dynamic loads, plus the couples and the internal
    damping. Returns max |residual| (N m), NaN if any is not finite."""
    point_loads(inertia, work.motion, rod, work.couples)
    balance(theta, rod, loads, work.frames, work.balance)
    add_couples(rod, work.frames, work.couples, work.balance.residual)
    add_internal_damping(rod, inertia, work.theta_rate, work.balance.residual)
    worst = 0.0
    for k in range(len(theta)):
        for i in range(3):
            r = work.balance.residual[k, i]
            if not np.isfinite(r):
                return np.nan
            worst = max(worst, abs(r))
    return worst


@njit(cache=True)
def step_residual(
    theta: np.ndarray, rod: Rod, loads: LoadCase, inertia: Inertia, old: Motion, scheme: Scheme, work: Work
) -> float:
    """The residual of one Newmark step ending at ``theta``: frames (eq. (21)-(23)),
    kinematics by Newmark from ``old``, the angles' rate by Newmark from
    ``work.angles_start``, then :func:`loads_residual`."""
    segment_frames(theta, rod.segment_lengths, work.frames)
    newmark(work.frames, old, scheme, work.motion)
    q, qd, qdd = work.angles_start[0], work.angles_start[1], work.angles_start[2]
    for k in range(len(theta)):
        _newmark_point(theta[k], q[k], qd[k], qdd[k], scheme, work.theta_rate[k], work.theta_acceleration[k])
    return loads_residual(theta, rod, loads, inertia, work)


@njit(cache=True)
def step_jacobian(
    theta: np.ndarray, rod: Rod, loads: LoadCase, inertia: Inertia, old: Motion, scheme: Scheme, work: Work,
    out: np.ndarray,
) -> None:  # fmt: skip
    """d(step residual)/d(theta), (3N, 3N), by forward differences of the compiled
    residual (one residual per column; the step's scale makes h = 1e-7 rad fine)."""
    n = len(theta)
    step_residual(theta, rod, loads, inertia, old, scheme, work)
    base = work.balance.residual.copy()
    h = 1e-7
    for k in range(n):
        for a in range(3):
            kept = theta[k, a]
            theta[k, a] = kept + h
            step_residual(theta, rod, loads, inertia, old, scheme, work)
            theta[k, a] = kept
            column = 3 * k + a
            for j in range(n):
                for b in range(3):
                    out[3 * j + b, column] = (work.balance.residual[j, b] - base[j, b]) / h


@njit(cache=True)
def newton(
    theta: np.ndarray, rod: Rod, loads: LoadCase, inertia: Inertia, old: Motion, scheme: Scheme, work: Work,
    inverse: np.ndarray, tolerance: float, max_iterations: int, contraction: float, broyden: bool,
) -> tuple[int, float, bool]:  # fmt: skip
    """Newton's iteration of one step from ``theta`` (updated in place) on an approximate
    inverse Jacobian ``inverse``, which with ``broyden`` each iteration improves by
    Broyden's ("good") rank-one update, so that an inverse kept from earlier steps
    converges superlinearly (at three matrix-vector products an iteration);
    each update is halved up to four times while it raises the residual. Returns
    (iterations, max |residual|, converged); it stops early (unconverged) when an
    iteration reduces the residual by less than ``contraction``, for the caller to
    refresh the Jacobian."""
    n = len(theta)
    size = 3 * n
    update = np.empty(size)
    before = np.empty(size)
    h_y = np.empty(size)
    s_h = np.empty(size)
    residual = work.balance.residual.reshape(size)
    worst = step_residual(theta, rod, loads, inertia, old, scheme, work)
    flat = theta.reshape(size)
    iterations = 0
    while np.isfinite(worst) and worst > tolerance and iterations < max_iterations:
        for j in range(size):
            d = 0.0
            for c in range(size):
                d += inverse[j, c] * residual[c]
            update[j] = d
            before[j] = residual[j]
        iterations += 1
        last = worst
        length = 1.0
        for _ in range(5):
            for j in range(size):
                flat[j] -= length * update[j]
            worst = step_residual(theta, rod, loads, inertia, old, scheme, work)
            if worst < last:
                break
            for j in range(size):
                flat[j] += length * update[j]
            length *= 0.5
        if not worst < last:
            worst = step_residual(theta, rod, loads, inertia, old, scheme, work)
            return iterations, worst, worst <= tolerance
        if not broyden:
            if not worst < contraction * last:
                return iterations, worst, worst <= tolerance
            continue
        # Broyden: H += (s - H y) (s^T H) / (s^T H y), s = -length update, y the residual's change.
        for j in range(size):
            d = 0.0
            for c in range(size):
                d += inverse[j, c] * (residual[c] - before[c])
            h_y[j] = d
        for c in range(size):
            d = 0.0
            for j in range(size):
                d -= length * update[j] * inverse[j, c]
            s_h[c] = d
        denominator = 0.0
        for j in range(size):
            denominator -= length * update[j] * h_y[j]
        if abs(denominator) > 1e-300:
            for j in range(size):
                u = (-length * update[j] - h_y[j]) / denominator
                for c in range(size):
                    inverse[j, c] += u * s_h[c]
        if not worst < contraction * last:
            return iterations, worst, worst <= tolerance
    return iterations, worst, worst <= tolerance


@njit(cache=True)
def advance(
    theta: np.ndarray, q_dot: np.ndarray, q_ddot: np.ndarray, motions: np.ndarray, rod: Rod, static_rod: Rod,
    inertia: Inertia, gamma: float, beta: float, dt: float, currents: np.ndarray, field: np.ndarray, work: Work,
    inverse: np.ndarray, fresh: np.ndarray, rtol: float, elastic_scale: float, max_iterations: int, broyden: bool,
    out_q: np.ndarray, out_q_dot: np.ndarray, out_q_ddot: np.ndarray, out_p: np.ndarray, out_R: np.ndarray,
    out_residual: np.ndarray, out_iterations: np.ndarray, out_refreshes: np.ndarray,
) -> int:  # fmt: skip
    """Steps of ``dt`` from ``theta``, ``q_dot``, ``q_ddot`` and the kinematics ``motions[0]``
    (flat, :func:`motion_size`), step j under ``currents[j]`` (K, n_coils) and ``field``.

    Each step starts from the angles' Taylor predictor q + dt q' + dt^2 q'' / 2 and runs :func:`newton` with
    ``inverse`` (3N, 3N) while ``fresh[0]`` says it belongs to this dt; when that does
    not converge quickly, it refreshes the Jacobian at the iterate (:func:`step_jacobian`)
    and goes on, up to ``max_iterations`` in all. Writes step j's state to ``out_*[j]`` and
    ``motions[j + 1]``, its Newton iterations and Jacobian refreshes; returns the number
    of steps that converged (it stops at the first
    that does not, whose residual, NaN if not finite, is in ``out_residual``)."""
    n = len(theta)
    scheme = Scheme(gamma, beta, dt)
    jacobian = np.empty((3 * n, 3 * n))
    predictor = np.empty((n, 3))
    q, qd, qdd = theta.copy(), q_dot.copy(), q_ddot.copy()
    for j in range(len(currents)):
        loads = LoadCase(currents[j], field, 1.0)
        tolerance = rtol * (moment_scale(static_rod, loads) + elastic_scale)
        old = motion_view(motions[j], n)
        work.angles_start[0] = q
        work.angles_start[1] = qd
        work.angles_start[2] = qdd
        for k in range(n):
            for a in range(3):
                predictor[k, a] = q[k, a] + dt * qd[k, a] + 0.5 * dt * dt * qdd[k, a]
        x = predictor.copy()
        iterations, worst, ok = 0, np.inf, False
        if fresh[0]:
            iterations, worst, ok = newton(
                x, rod, loads, inertia, old, scheme, work, inverse, tolerance, 10, 0.9, broyden
            )
        while not ok and iterations < max_iterations:
            if not np.isfinite(worst):
                x[:, :] = predictor
            step_jacobian(x.copy(), rod, loads, inertia, old, scheme, work, jacobian)
            if not invert(jacobian, inverse):  # a singular Jacobian: the step fails, and says so
                fresh[0] = False
                break
            fresh[0] = True
            out_refreshes[j] += 1
            more, worst, ok = newton(
                x, rod, loads, inertia, old, scheme, work, inverse, tolerance, min(12, max_iterations - iterations),
                0.6, broyden,
            )  # fmt: skip
            iterations += max(more, 1)
        out_residual[j] = worst if np.isfinite(worst) else np.nan
        out_iterations[j] = iterations
        if not ok:
            fresh[0] = False
            return j
        # work holds the last residual's state, the converged one's: its angle rates too.
        qd[:, :] = work.theta_rate
        qdd[:, :] = work.theta_acceleration
        q[:, :] = x
        out_q[j] = q
        out_q_dot[j] = qd
        out_q_ddot[j] = qdd
        out_p[j] = work.frames.p_base_node
        out_R[j] = work.frames.R_base_node
        _pack(work.motion, motions[j + 1])
    return len(currents)


@njit(cache=True)
def invert(matrix: np.ndarray, out: np.ndarray) -> bool:
    """out = matrix^-1 by Gauss-Jordan elimination with partial pivoting, in plain loops
    (LAPACK's threads, on a small machine, cost far more than the flops); ``matrix`` is
    overwritten. Returns False (``out`` undefined) if a pivot vanishes."""
    size = len(matrix)
    for i in range(size):
        for j in range(size):
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(size):
        pivot = c
        for r in range(c + 1, size):
            if abs(matrix[r, c]) > abs(matrix[pivot, c]):
                pivot = r
        if matrix[pivot, c] == 0.0:
            return False
        if pivot != c:
            for j in range(size):
                matrix[c, j], matrix[pivot, j] = matrix[pivot, j], matrix[c, j]
                out[c, j], out[pivot, j] = out[pivot, j], out[c, j]
        scale = 1.0 / matrix[c, c]
        for j in range(size):
            matrix[c, j] *= scale
            out[c, j] *= scale
        for r in range(size):
            factor = matrix[r, c]
            if r == c or factor == 0.0:
                continue
            for j in range(size):
                matrix[r, j] -= factor * matrix[c, j]
                out[r, j] -= factor * out[c, j]
    return True


@njit(cache=True)
def _pack(motion: Motion, flat: np.ndarray) -> None:
    """Copy ``motion`` into ``flat`` in :func:`motion_view`'s order."""
    i = 0
    for part in (motion.p_mid, motion.v_mid, motion.a_mid, motion.p_node, motion.v_node, motion.a_node):
        for row in range(part.shape[0]):
            for c in range(3):
                flat[i] = part[row, c]
                i += 1
    for k in range(motion.R_base_mid.shape[0]):
        for r in range(3):
            for c in range(3):
                flat[i] = motion.R_base_mid[k, r, c]
                i += 1
    for part in (motion.w_mid, motion.dw_mid):
        for row in range(part.shape[0]):
            for c in range(3):
                flat[i] = part[row, c]
                i += 1
