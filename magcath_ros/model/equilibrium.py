"""The discrete equilibrium of Section III-B, compiled: the segment frames of
eq. (21)-(23), the loads of eq. (1)-(4) and (11)-(12), the tip-to-base
recursion of eq. (5)-(10), and the residual of eq. (20).

Unknowns are the segment angles ``theta`` (N, 3): theta_x, theta_y (bending)
and theta_z (torsion) of each segment, rad. Every kernel is a plain loop over
the segments with the rod's constants in a :class:`Rod` and the load case
(currents, field, dead-load scale) in a :class:`LoadCase`, NamedTuples of one
type each (so each kernel compiles once); nothing in the loops allocates.

The recursion runs from the tip (frame N+1 of the paper, node N here) to the
clamp, one segment at a time, as eq. (5)-(10) do; it is written once, in
:mod:`magcath_ros.model.recursion`, which the Jacobian and the buckling check
walk too. Its vectors are in the base frame rather than in frame K: every
force is a dead load, so eq. (5)'s ``R_{K,1} Delta W`` is Delta W expressed in
frame K, and ``R_{K,K+1} F_{K+1}`` the same force as before. The moment about
the cut is rotated into the cut's frame once, at eq. (20). The residual, in N m, is ``C X - S M`` of eq. (20)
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
from magcath_ros.model.recursion import (
    MIDPOINT,
    PAPER,
    Frames,
    LoadCase,
    Rod,
    carry_force,
    carry_moment,
    coil_moment,
    cut_frame,
    loads_about_cut,
    new_walk,
    node_force,
    node_loads,
    place_cut,
    segment_loads,
    start_at_tip,
)

__all__ = ["MIDPOINT", "PAPER", "SCHEMES", "SCHEME_CODES", "SCHEME_ORDER", "Balance", "Frames", "LoadCase", "Rod"]

SCHEMES = ("midpoint", "paper")
SCHEME_CODES = {"paper": PAPER, "midpoint": MIDPOINT}
#: Each scheme's order of convergence in the segments' length (measured: paper 0.99,
#: midpoint 2.08, ``bench/results/accuracy.md``).
SCHEME_ORDER = {"paper": 1, "midpoint": 2}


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
def balance(theta: np.ndarray, rod: Rod, loads: LoadCase, frames: Frames, out: Balance) -> tuple[float, float]:
    """The tip-to-base recursion (3)-(12) and the residual (20). Writes ``out``.

    For segment k, the loads distal of node k+1 move to the scheme's cut with
    the part of the segment's own Delta W and section torque that lies distal
    of it (eq. (5)-(6), :func:`recursion.loads_about_cut`); eq. (20) balances
    their moment there; then the walk moves on to node k, adding the segment's
    loads and node k's coil set (eq. (9)-(12), :func:`recursion.carry_moment`).
    Returns (largest |residual|, largest |M_cut|), both N m.
    """
    walk = new_walk()
    moment_in_cut_frame = np.empty(3)
    start_at_tip(rod, frames, loads, walk)
    worst, elastic, finite = 0.0, 0.0, True
    for k in range(len(theta) - 1, -1, -1):
        segment_loads(rod, frames, k, loads, walk)
        share = place_cut(rod, frames, k, walk)
        loads_about_cut(walk, loads.field, share, out.force_cut[k], out.moment_cut[k])
        la.matTvec(cut_frame(rod, frames, k), out.moment_cut[k], moment_in_cut_frame)
        # Eq. (20): K (theta - theta_rest) / dz = M in the cut's frame.
        K, rest, dz = rod.stiffness[k], rod.rest_angles[k], rod.segment_lengths[k]
        for i in range(3):
            elastic_moment = (
                K[i, 0] * (theta[k, 0] - rest[0])
                + K[i, 1] * (theta[k, 1] - rest[1])
                + K[i, 2] * (theta[k, 2] - rest[2])
            ) / dz
            r = elastic_moment - moment_in_cut_frame[i]
            out.residual[k, i] = r
            finite = finite and np.isfinite(r)
            worst = max(worst, abs(r))
            elastic = max(elastic, abs(moment_in_cut_frame[i]))
        node_loads(rod, frames, k, loads, walk)
        carry_moment(frames, k, loads.field, walk)
        carry_force(walk)
    if not finite:
        return np.nan, np.nan
    return worst, elastic


@njit(cache=True)
def moment_scale(rod: Rod, loads: LoadCase) -> float:
    """A typical load moment of a load case, N m, for relative tolerances:
    sum |mu| sum |B| plus the dead couples and L times the dead forces."""
    magnetic = 0.0
    for moment_per_ampere in (rod.node_moment_per_ampere, rod.segment_moment_per_ampere):
        for k in range(moment_per_ampere.shape[0]):
            for a in range(3):
                magnetic += abs(coil_moment(moment_per_ampere[k], loads.currents, a))
    field_sum = abs(loads.field[0]) + abs(loads.field[1]) + abs(loads.field[2])
    f = np.empty(3)
    forces = np.abs(rod.segment_weight).sum()
    for n in range(len(rod.node_weight)):
        node_force(rod, n, 1.0, f)
        forces += abs(f[0]) + abs(f[1]) + abs(f[2])
    dead = np.abs(rod.tip_moment).sum() + rod.segment_lengths.sum() * forces
    return magnetic * field_sum + abs(loads.scale) * dead


@njit(cache=True)
def evaluate(theta: np.ndarray, rod: Rod, loads: LoadCase, frames: Frames, out: Balance) -> tuple[float, float]:
    """Frames, then balance: (largest |residual|, largest |M_cut|)."""
    segment_frames(theta, rod.segment_lengths, frames)
    return balance(theta, rod, loads, frames, out)
