"""Splitting the catheter into N segments, and the loads on that split.

Segment boundaries fall on every coil set's position, so that each set's
torque and weight act at a node (as the distal set does at the tip, frame N+1
in eq. (3)-(4)) and the discrete model converges to the continuum rod as N
grows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcath_ros.model.catheter import Catheter


def node_arc_lengths(catheter: Catheter, segments: int) -> np.ndarray:
    """Arc lengths s_0 = 0 < ... < s_N = L of the segment ends, m, shape (N+1,).

    The intervals between coil sets get segments in proportion to their
    lengths (largest remainder, at least one each), evenly spaced inside.
    """
    length = catheter.tube.length
    inner = sorted({s.position for s in catheter.coil_sets if 0.0 < s.position < length})
    breaks = np.array([0.0, *inner, length])
    spans = np.diff(breaks)
    if segments < len(spans):
        raise ValueError(
            f"segments={segments} is too few: the coil sets at {inner} m split the catheter into "
            f"{len(spans)} intervals, each needing at least one segment"
        )
    share = spans / length * segments
    counts = np.maximum(1, np.floor(share).astype(int))
    while counts.sum() < segments:
        counts[np.argmax(share - counts)] += 1
    while counts.sum() > segments:
        counts[np.argmax(np.where(counts > 1, counts - share, -np.inf))] -= 1
    pieces = [np.linspace(a, b, n + 1)[:-1] for a, b, n in zip(breaks[:-1], breaks[1:], counts, strict=True)]
    return np.concatenate([*pieces, [length]])


@dataclass(frozen=True)
class LoadLayout:
    """Where the loads of a catheter sit on a given split (no currents yet).

    ``node_moment_per_ampere[k]`` maps the coil currents to the magnetic moment
    of the set at node k in that node's frame (eq. (1)-(2)), A m^2 / A.
    """

    arc_lengths: np.ndarray  # (N+1,) m
    segment_lengths: np.ndarray  # (N,) m, the paper's Delta z
    node_moment_per_ampere: np.ndarray  # (N+1, 3, n_coils)
    node_weight: np.ndarray  # (N+1, 3) N, coil-set weights, base frame
    segment_weight: np.ndarray  # (N, 3) N, the lumped Delta W of each segment, base frame
    tip_force: np.ndarray  # (3,) N, base frame
    tip_moment: np.ndarray  # (3,) N m, base frame
    has_distributed: bool


def layout_loads(catheter: Catheter, arc_lengths: np.ndarray) -> LoadLayout:
    """Attach each coil set to the node at its position and lump the tube's
    net weight per segment (Delta W, at the segment centre, eq. (5)-(6))."""
    n_nodes = len(arc_lengths)
    coils = catheter.coils
    moment = np.zeros((n_nodes, 3, len(coils)))
    weight = np.zeros((n_nodes, 3))
    gravity = np.asarray(catheter.gravity, dtype=float)
    column = 0
    for coil_set in catheter.coil_sets:
        k = int(np.argmin(np.abs(arc_lengths - coil_set.position)))
        if not np.isclose(arc_lengths[k], coil_set.position, rtol=0.0, atol=1e-12 * catheter.tube.length):
            raise AssertionError(f"coil set {coil_set.name!r} does not sit on a node")  # node_arc_lengths bug
        for coil in coil_set.coils:
            moment[k, :, column] = coil.moment_per_ampere
            column += 1
        weight[k] += coil_set.mass * gravity
    # A set at the clamp (s = 0) loads only the clamp: it cannot bend the catheter.
    moment[0] = 0.0
    weight[0] = 0.0
    dz = np.diff(arc_lengths)
    segment_weight = dz[:, None] * catheter.distributed_load[None, :]
    return LoadLayout(
        arc_lengths=arc_lengths,
        segment_lengths=dz,
        node_moment_per_ampere=moment,
        node_weight=weight,
        segment_weight=segment_weight,
        tip_force=np.asarray(catheter.tip_force, dtype=float),
        tip_moment=np.asarray(catheter.tip_moment, dtype=float),
        has_distributed=bool(np.any(segment_weight)),
    )
