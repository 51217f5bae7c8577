"""Splitting the catheter into N segments, and the loads and stiffness on that split.

Segment boundaries fall on every coil set's position, so that a point set's
torque and weight act at a node (as the distal set does at the tip, frame N+1
in eq. (3)-(4)), and on both ends of every coil section and every piece of
rest curvature (beyond the paper), so that each segment lies wholly inside or
outside them and the discrete model converges to the continuum rod as N grows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcath_ros.model.catheter import Catheter, CoilSet


def node_arc_lengths(catheter: Catheter, segments: int) -> np.ndarray:
    """Arc lengths s_0 = 0 < ... < s_N = L of the segment ends, m, shape (N+1,).

    The intervals between coil sets get segments in proportion to their
    lengths (largest remainder, at least one each), evenly spaced inside.
    """
    length = catheter.tube.length
    inner = interior_breaks(catheter)
    breaks = np.array([0.0, *inner, length])
    spans = np.diff(breaks)
    if segments < len(spans):
        raise ValueError(
            f"segments={segments} is too few: the coil sets, their sections and the rest-curvature "
            f"pieces at {inner} m split the catheter into {len(spans)} intervals, each needing at least one segment"
        )
    share = spans / length * segments
    counts = np.maximum(1, np.floor(share).astype(int))
    while counts.sum() < segments:
        counts[np.argmax(share - counts)] += 1
    while counts.sum() > segments:
        counts[np.argmax(np.where(counts > 1, counts - share, -np.inf))] -= 1
    pieces = [np.linspace(a, b, n + 1)[:-1] for a, b, n in zip(breaks[:-1], breaks[1:], counts, strict=True)]
    return np.concatenate([*pieces, [length]])


def interior_breaks(catheter: Catheter) -> list[float]:
    """The distinct break points strictly between the clamp and the tip, ascending, m."""
    return sorted({x for x in break_points(catheter) if 0.0 < x < catheter.tube.length})


def minimum_segments(catheter: Catheter) -> int:
    """The fewest segments :func:`node_arc_lengths` accepts: one per interval between break points."""
    return len(interior_breaks(catheter)) + 1


def break_points(catheter: Catheter) -> list[float]:
    """Arc lengths (m) where a segment boundary must fall: coil sets, both ends of
    their sections, both ends of the rest-curvature pieces."""
    points = [s.position for s in catheter.coil_sets]
    points += [s.start for s in catheter.coil_sets if s.length > 0.0]
    points += [x for piece in catheter.rest_curvature for x in (piece.start, piece.end)]
    return points


@dataclass(frozen=True)
class LoadLayout:
    """Where the loads of a catheter sit on a given split (no currents yet).

    ``node_moment_per_ampere[k]`` maps the coil currents to the magnetic moment
    of the point sets at node k in that node's frame (eq. (1)-(2)), A m^2 / A;
    ``segment_moment_per_ampere[k]`` the same for the share of a coil section
    that segment k carries, in the frame of the segment's arc midpoint (beyond
    the paper: the section's torque spread along it, each turn in its own frame).
    """

    arc_lengths: np.ndarray  # (N+1,) m
    segment_lengths: np.ndarray  # (N,) m, the paper's Delta z
    node_moment_per_ampere: np.ndarray  # (N+1, 3, n_coils)
    segment_moment_per_ampere: np.ndarray  # (N, 3, n_coils)
    node_weight: np.ndarray  # (N+1, 3) N, point coil-set weights, base frame
    segment_weight: np.ndarray  # (N, 3) N, the lumped Delta W of each segment (tube and sections), base frame
    tip_force: np.ndarray  # (3,) N, base frame
    tip_moment: np.ndarray  # (3,) N m, base frame


def layout_loads(catheter: Catheter, arc_lengths: np.ndarray) -> LoadLayout:
    """Attach each point coil set to the node at its position, spread each coil
    section over its segments, and lump the net weight per segment (Delta W,
    at the segment centre, eq. (5)-(6))."""
    n_nodes = len(arc_lengths)
    coils = catheter.coils
    moment = np.zeros((n_nodes, 3, len(coils)))
    segment_moment = np.zeros((n_nodes - 1, 3, len(coils)))
    weight = np.zeros((n_nodes, 3))
    gravity = np.asarray(catheter.gravity, dtype=float)
    dz = np.diff(arc_lengths)
    segment_weight = dz[:, None] * catheter.distributed_load[None, :]
    column = 0
    for coil_set in catheter.coil_sets:
        _check_on_tube(coil_set, catheter.tube.length)
        columns = slice(column, column + len(coil_set.coils))
        column += len(coil_set.coils)
        if coil_set.length > 0.0:
            set_moment, set_weight = section_loads(coil_set, coil_set.position, arc_lengths, gravity)
            segment_moment[:, :, columns] += set_moment
            segment_weight += set_weight
            continue
        k = node_at(arc_lengths, coil_set.position, catheter.tube.length, coil_set.name)
        moment[k, :, columns] = set_moment_per_ampere(coil_set)
        weight[k] += coil_set.mass * gravity
    # A set at the clamp (s = 0) loads only the clamp: it cannot bend the catheter.
    moment[0] = 0.0
    weight[0] = 0.0
    return LoadLayout(
        arc_lengths=arc_lengths,
        segment_lengths=dz,
        node_moment_per_ampere=moment,
        segment_moment_per_ampere=segment_moment,
        node_weight=weight,
        segment_weight=segment_weight,
        tip_force=np.asarray(catheter.tip_force, dtype=float),
        tip_moment=np.asarray(catheter.tip_moment, dtype=float),
    )


def _check_on_tube(coil_set: CoilSet, length: float) -> None:
    """``ValueError`` for a coil set not wholly on the tube [0, ``length``] m. The YAML loader
    checks this; a catheter built in code (``dataclasses.replace``) is checked here, where a
    section past the tip would otherwise lose the moment and weight of the part beyond it."""
    if coil_set.start < 0.0 or coil_set.position > length:
        raise ValueError(
            f"coil set {coil_set.name!r}: [{coil_set.start:.6g}, {coil_set.position:.6g}] m "
            f"does not lie on the tube [0, {length:.6g}] m"
        )


def set_moment_per_ampere(coil_set: CoilSet) -> np.ndarray:
    """(3, k) A m^2 per A: the moment of each of the set's k coils per ampere, in the set's frame."""
    return np.array([coil.moment_per_ampere for coil in coil_set.coils]).reshape(-1, 3).T


def section_loads(
    coil_set: CoilSet, position: float, arc_lengths: np.ndarray, gravity: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A coil section ending at ``position`` (m), spread over the segments it covers: each
    segment's moment per ampere of its coils (N, 3, k) and its weight (N, 3), in proportion
    to the share of the section inside it."""
    share = section_shares(position - coil_set.length, position, arc_lengths)
    return share[:, None, None] * set_moment_per_ampere(coil_set)[None], share[:, None] * (coil_set.mass * gravity)


def node_at(arc_lengths: np.ndarray, position: float, length: float, what: str) -> int:
    """The node at arc length ``position`` (m); it exists by construction of the split."""
    k = int(np.argmin(np.abs(arc_lengths - position)))
    if not np.isclose(arc_lengths[k], position, rtol=0.0, atol=1e-12 * length):
        raise AssertionError(f"{what!r} at {position} m does not sit on a node")  # node_arc_lengths bug
    return k


def section_shares(start: float, end: float, arc_lengths: np.ndarray) -> np.ndarray:
    """Each segment's share of [start, end] (m): dz / (end - start) inside it, 0 outside, (N,)."""
    lo = np.maximum(arc_lengths[:-1], start)
    hi = np.minimum(arc_lengths[1:], end)
    return np.maximum(hi - lo, 0.0) / (end - start)


def segment_stiffness(catheter: Catheter, arc_lengths: np.ndarray, section: np.ndarray) -> np.ndarray:
    """K_k of eq. (20) per segment, (N, 3, 3) N m^2: the tube's ``section`` stiffness,
    times the coil section's stiffness factor where a segment lies inside one."""
    factor = np.ones(len(arc_lengths) - 1)
    for coil_set in catheter.coil_sets:
        if coil_set.length > 0.0:
            inside = section_shares(coil_set.start, coil_set.position, arc_lengths) > 0.0
            factor[inside] = coil_set.stiffness_factor
    return factor[:, None, None] * section[None, :, :]


def rest_angles(catheter: Catheter, arc_lengths: np.ndarray) -> np.ndarray:
    """theta_rest of each segment (rad, (N, 3)): the unloaded catheter's curvature
    times dz (beyond the paper, whose rest shape is a virtual tip force)."""
    dz = np.diff(arc_lengths)
    theta = np.zeros((len(dz), 3))
    for piece in catheter.rest_curvature:
        inside = section_shares(piece.start, piece.end, arc_lengths) > 0.0
        theta[inside] = dz[inside, None] * np.asarray(piece.curvature)[None, :]
    return theta
