"""The discrete equilibrium of Section III-B, compiled: the segment frames of
eq. (21)-(23), the loads of eq. (1)-(4) and (11)-(12), the tip-to-base
recursion of eq. (5)-(10), and the residual of eq. (20).

Unknowns are the segment angles ``theta`` (N, 3): theta_x, theta_y (bending)
and theta_z (torsion) of each segment, rad. Every kernel is a plain loop over
the segments with the rod's constants in a :class:`Rod` and the load case as
(currents, field, dead-load scale); nothing in the loops allocates.

The recursion runs from the tip (frame N+1 of the paper, node N here) to the
clamp, one segment at a time, as eq. (5)-(10) do. We keep its vectors in the
base frame rather than in frame K: every force is a dead load, so eq. (5)'s
``R_{K,1} Delta W`` is Delta W expressed in frame K, and ``R_{K,K+1} F_{K+1}``
the same force as before. The moment about the cut is rotated into the cut's
frame once, at eq. (20). The residual, in N m, is ``C X - S M`` of eq. (20)
divided through by S, i.e. ``K (theta - theta_rest) / dz - M_cut`` with
K = S^-1 C dz the segment stiffness and theta_rest the unloaded angles (zero
in the paper; a rest curvature beyond it).

Two schemes choose the cut:

``paper`` (``PAPER``)
    The published discretisation: the moment at each segment's proximal end
    (frame K in eq. (9)-(10)) bends the whole segment. First order in 1/N.
``midpoint`` (``MIDPOINT``)
    Our higher-order scheme (not in the paper): the moment at the segment's
    arc midpoint, in the midpoint frame, bends the segment. The segment's own
    Delta W splits in halves about the cut; the distal half acts at the chord
    midpoint between the cut and the distal node. Second order in 1/N.

Departures from the paper, each beyond what it models: a coil section (a set
of real length) spreads its torque and weight over its segments; a segment's
share of the torque acts in the frame of its arc midpoint and its weight at
its centre, like Delta W, so that in the midpoint scheme half of each lies
distal of the cut.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from magcath_ros.model import linalg3 as la
from magcath_ros.model import so3

PAPER, MIDPOINT = 0, 1
SCHEMES = ("midpoint", "paper")
SCHEME_CODES = {"paper": PAPER, "midpoint": MIDPOINT}


class Rod(NamedTuple):
    """The discretised catheter's constants (SI units, base frame), as the kernels take them.

    ``node_moment_per_ampere[n]`` maps the currents to the point coil sets'
    moment at node n in the node's frame (eq. (1)-(2)); ``segment_moment_per_ampere[k]``
    to the share of a coil section segment k carries, in its midpoint frame.
    Dead loads are given at full scale; a load case scales them.
    """

    segment_lengths: np.ndarray  # (N,) m, Delta z
    stiffness: np.ndarray  # (N, 3, 3) N m^2, K = S^-1 C Delta z of eq. (20)
    rest_angles: np.ndarray  # (N, 3) rad, the unloaded catheter's angles
    node_moment_per_ampere: np.ndarray  # (N+1, 3, n_coils) A m^2 / A
    segment_moment_per_ampere: np.ndarray  # (N, 3, n_coils) A m^2 / A
    node_weight: np.ndarray  # (N+1, 3) N
    segment_weight: np.ndarray  # (N, 3) N, Delta W
    tip_force: np.ndarray  # (3,) N
    tip_moment: np.ndarray  # (3,) N m
    scheme: int  # PAPER or MIDPOINT


class Frames(NamedTuple):
    """Frames and points of one set of angles, eq. (21)-(23), base frame."""

    R_base_node: np.ndarray  # (N+1, 3, 3): frame of each segment end, clamp (0) to tip (N)
    p_base_node: np.ndarray  # (N+1, 3) m
    R_base_mid: np.ndarray  # (N, 3, 3): frame at each segment's arc midpoint
    p_base_mid: np.ndarray  # (N, 3) m: each segment's arc midpoint (its centre)


class Balance(NamedTuple):
    """The loads distal of each segment's cut and the residual of eq. (20)."""

    force_cut: np.ndarray  # (N, 3) N, base frame: total force distal of the cut
    moment_cut: np.ndarray  # (N, 3) N m, base frame: their moment about the cut point
    residual: np.ndarray  # (N, 3) N m, cut frame


@njit(cache=True)
def new_frames(n: int) -> Frames:
    return Frames(np.empty((n + 1, 3, 3)), np.empty((n + 1, 3)), np.empty((n, 3, 3)), np.empty((n, 3)))


@njit(cache=True)
def new_balance(n: int) -> Balance:
    return Balance(np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)))


@njit(cache=True)
def segment_frames(theta: np.ndarray, segment_lengths: np.ndarray, frames: Frames) -> None:
    """Eq. (21)-(23) chained from the clamp: R_{k+1} = R_k exp(hat(theta_k)) and
    p_{k+1} = p_k + R_k J_l(theta_k) e_z dz_k, and the same for each segment's
    proximal half (its arc midpoint). Writes ``frames``."""
    R, p, R_mid, p_mid = frames
    E = np.empty((3, 3))
    chord = np.empty(3)
    for i in range(3):
        p[0, i] = 0.0
        for j in range(3):
            R[0, i, j] = 1.0 if i == j else 0.0
    for k in range(len(segment_lengths)):
        dz = segment_lengths[k]
        so3.segment_map(theta[k], 1.0, E, chord)
        la.matmul(R[k], E, R[k + 1])
        for i in range(3):
            p[k + 1, i] = p[k, i] + dz * (R[k, i, 0] * chord[0] + R[k, i, 1] * chord[1] + R[k, i, 2] * chord[2])
        so3.segment_map(theta[k], 0.5, E, chord)
        la.matmul(R[k], E, R_mid[k])
        for i in range(3):
            p_mid[k, i] = p[k, i] + 0.5 * dz * (R[k, i, 0] * chord[0] + R[k, i, 1] * chord[1] + R[k, i, 2] * chord[2])


@njit(cache=True)
def moment_in_base(R: np.ndarray, moment_per_ampere: np.ndarray, currents: np.ndarray, out: np.ndarray) -> None:
    """out = R (moment_per_ampere @ currents): a coil moment (eq. (1)-(2)) in the base frame, A m^2."""
    for i in range(3):
        out[i] = 0.0
    for a in range(3):
        mu = 0.0
        for c in range(len(currents)):
            mu += moment_per_ampere[a, c] * currents[c]
        for i in range(3):
            out[i] += R[i, a] * mu


@njit(cache=True)
def node_force(rod: Rod, n: int, scale: float, out: np.ndarray) -> None:
    """Dead force at node n, N: its coil set's weight (eq. (3), (11)), and at the tip the tip force."""
    tip = 1.0 if n == len(rod.node_weight) - 1 else 0.0
    for i in range(3):
        out[i] = scale * (rod.node_weight[n, i] + tip * rod.tip_force[i])


@njit(cache=True)
def balance(
    theta: np.ndarray, rod: Rod, currents: np.ndarray, field: np.ndarray, scale: float, frames: Frames, out: Balance
) -> tuple[float, float]:
    """The tip-to-base recursion (3)-(12) and the residual (20). Writes ``out``.

    ``F`` and ``M`` hold the force and the moment about node k+1 of every load
    distal of node k+1. For segment k, eq. (5)-(6) move them to the cut: the
    proximal end p_k (paper) or the arc midpoint (midpoint), adding the
    segment's Delta W at its centre (``Q``, eq. (6)) and its share of a coil
    section's torque. Then node k's loads join: the torque mu x B of a coil
    set (eq. (4), (12)) in the node's frame, and its weight (eq. (3), (11)).
    Returns (largest |residual|, largest |M_cut|), both N m.
    """
    R, p, R_mid, p_mid = frames
    n = len(theta)
    midpoint = rod.scheme == MIDPOINT
    F = np.empty(3)
    M = np.empty(3)
    a = np.empty(3)
    f = np.empty(3)
    W = np.empty(3)
    arm = np.empty(3)
    M_cut_frame = np.empty(3)
    # The tip, eq. (3)-(4): the distal set's weight and torque, the tip force and couple.
    moment_in_base(R[n], rod.node_moment_per_ampere[n], currents, a)
    node_force(rod, n, scale, F)
    la.cross(a, field, M)
    for i in range(3):
        M[i] += scale * rod.tip_moment[i]
    worst, elastic, finite = 0.0, 0.0, True
    for k in range(n - 1, -1, -1):
        for i in range(3):
            W[i] = scale * rod.segment_weight[k, i]
        moment_in_base(R_mid[k], rod.segment_moment_per_ampere[k], currents, a)  # the segment's share of a section
        F_cut, m_cut = out.force_cut[k], out.moment_cut[k]
        if midpoint:
            # Cut at the arc midpoint: half of Delta W, at the chord midpoint towards node k+1.
            for i in range(3):
                arm[i] = p[k + 1, i] - p_mid[k, i]
                F_cut[i] = F[i] + 0.5 * W[i]
                m_cut[i] = M[i]
            la.add_cross(arm, F, 1.0, m_cut)
            la.add_cross(arm, W, 0.25, m_cut)  # (p_quarter - p_mid) x W/2, p_quarter - p_mid = arm/2
            la.add_cross(a, field, 0.5, m_cut)
            la.matTvec(R_mid[k], m_cut, M_cut_frame)
        else:
            # Cut at node k, eq. (5)-(6): P_{K,K+1} x F_{K+1} + Q_{K,K+1} x Delta W.
            for i in range(3):
                arm[i] = p[k + 1, i] - p[k, i]
                F_cut[i] = F[i] + W[i]
                m_cut[i] = M[i]
            la.add_cross(arm, F, 1.0, m_cut)
            for i in range(3):
                arm[i] = p_mid[k, i] - p[k, i]
            la.add_cross(arm, W, 1.0, m_cut)
            la.add_cross(a, field, 1.0, m_cut)
            la.matTvec(R[k], m_cut, M_cut_frame)
        # Eq. (20): K (theta - theta_rest) / dz = M in the cut's frame.
        K, rest, dz = rod.stiffness[k], rod.rest_angles[k], rod.segment_lengths[k]
        for i in range(3):
            elastic_moment = (
                K[i, 0] * (theta[k, 0] - rest[0])
                + K[i, 1] * (theta[k, 1] - rest[1])
                + K[i, 2] * (theta[k, 2] - rest[2])
            ) / dz
            r = elastic_moment - M_cut_frame[i]
            out.residual[k, i] = r
            finite = finite and np.isfinite(r)
            worst = max(worst, abs(r))
            elastic = max(elastic, abs(M_cut_frame[i]))
        # Move F, M to node k and add segment k's loads and node k's (eq. (9)-(10)).
        for i in range(3):
            arm[i] = p[k + 1, i] - p[k, i]
        la.add_cross(arm, F, 1.0, M)
        for i in range(3):
            arm[i] = p_mid[k, i] - p[k, i]
        la.add_cross(arm, W, 1.0, M)
        la.add_cross(a, field, 1.0, M)
        moment_in_base(R[k], rod.node_moment_per_ampere[k], currents, a)
        la.add_cross(a, field, 1.0, M)
        node_force(rod, k, scale, f)
        for i in range(3):
            F[i] += W[i] + f[i]
    if not finite:
        return np.nan, np.nan
    return worst, elastic


@njit(cache=True)
def moment_scale(rod: Rod, currents: np.ndarray, field: np.ndarray, scale: float) -> float:
    """A typical load moment of a load case, N m, for relative tolerances:
    sum |mu| sum |B| plus the dead couples and L times the dead forces."""
    magnetic = 0.0
    for moment_per_ampere in (rod.node_moment_per_ampere, rod.segment_moment_per_ampere):
        for k in range(moment_per_ampere.shape[0]):
            for a in range(3):
                mu = 0.0
                for c in range(len(currents)):
                    mu += moment_per_ampere[k, a, c] * currents[c]
                magnetic += abs(mu)
    field_sum = abs(field[0]) + abs(field[1]) + abs(field[2])
    f = np.empty(3)
    forces = np.abs(rod.segment_weight).sum()
    for n in range(len(rod.node_weight)):
        node_force(rod, n, 1.0, f)
        forces += abs(f[0]) + abs(f[1]) + abs(f[2])
    dead = np.abs(rod.tip_moment).sum() + rod.segment_lengths.sum() * forces
    return magnetic * field_sum + abs(scale) * dead


@njit(cache=True)
def evaluate(
    theta: np.ndarray, rod: Rod, currents: np.ndarray, field: np.ndarray, scale: float, frames: Frames, out: Balance
) -> tuple[float, float]:
    """Frames, then balance: (largest |residual|, largest |M_cut|)."""
    segment_frames(theta, rod.segment_lengths, frames)
    return balance(theta, rod, currents, field, scale, frames, out)
