"""The paper's error metrics between a measured and a predicted centreline (Section IV-D).

Liu et al. measure the catheter on one MR image plane: markers picked on the shaft
are fitted to a curve, the model's segment end points are marked on that curve, and
"the lateral distance between a pair of two corresponding segment points from the
actual shape and the estimated shape gives the error in the catheter's shape
estimation for this point"; the tip error is that distance at the tip, the RMS error
runs over all segment points, and "all lateral distances and the deflection errors
are calculated in 2D" (Section IV-D, V-C). This module makes those rules exact:

* **Image plane.** Points are projected onto the image plane by keeping the base-frame
  coordinates ``plane_axes`` (default ``(0, 2)``: x and z, the plane of the planar
  cases of Section V-A). A *lateral distance* is the Euclidean distance between two
  projected points, in m.
* **Measured curve.** The measured shape is the polyline through the picked points in
  the order recorded, the first at the clamp and the last at the tip.
* **Matching.** Segment end point k of the model (arc length s_k of
  :func:`~magcath_ros.model.discretisation.node_arc_lengths`) is matched with the
  point of the measured polyline at the same *fraction* s_k / L of its projected
  length, by linear interpolation: node 0 with the first picked point, the tip with
  the last. Normalising by the polyline's own length keeps the picking noise (which
  lengthens a polyline) and the shortening by projection out of the matching.
* **Errors of a step.** ``point_errors[k-1]`` is the lateral distance at segment end
  point k = 1..N (the clamp, fixed in both, is left out); ``tip_error`` is the one at
  k = N; ``rms_error`` is the root mean square over k = 1..N; ``max_error`` the largest.
* **Deflection** (Fig. 17(a)): the lateral distance of the measured tip from the
  measured tip of the session's rest step.

No ROS imports; SI units (m).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

IMAGE_PLANE_AXES: tuple[int, ...] = (0, 2)


def project(points: np.ndarray, plane_axes: Sequence[int] = IMAGE_PLANE_AXES) -> np.ndarray:
    """Points (K, 3) (m, base frame) in image-plane coordinates (K, len(plane_axes))."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected points of shape (K, 3), got {p.shape}")
    return p[:, list(plane_axes)]


def chord_fractions(points: np.ndarray) -> np.ndarray:
    """Cumulative chord length of the polyline through ``points`` (K, d) at each point, as a
    fraction of its length (K,): 0 at the first point, 1 at the last. ``ValueError`` for
    fewer than two points, non-finite points or a polyline of zero length."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or len(p) < 2:
        raise ValueError(f"a measured shape needs at least 2 points, got {len(p) if p.ndim == 2 else p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("measured points must be finite")
    cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if cumulative[-1] <= 0.0:
        raise ValueError("the measured shape has zero length")
    return cumulative / cumulative[-1]


def resample_polyline(points: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """The points of the polyline through ``points`` (K, d) at ``fractions`` (M,) of its length.

    Fraction 0 is the first point, 1 the last; in between, linear interpolation along
    the cumulative chord length (:func:`chord_fractions`, whose errors it raises).
    """
    p = np.asarray(points, dtype=float)
    at = chord_fractions(p)
    f = np.clip(np.asarray(fractions, dtype=float), 0.0, 1.0)
    return np.column_stack([np.interp(f, at, p[:, j]) for j in range(p.shape[1])])


def resample_weights(points: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """W (M, K) with ``W @ points`` = :func:`resample_polyline` (``points``, ``fractions``): how
    each resampled point depends on the picked points, the chord lengths held fixed."""
    at = chord_fractions(points)
    f = np.clip(np.asarray(fractions, dtype=float), 0.0, 1.0)
    i = np.clip(np.searchsorted(at, f, side="right") - 1, 0, len(at) - 2)
    span = at[i + 1] - at[i]
    w = np.divide(f - at[i], span, out=np.zeros_like(f), where=span > 0.0)
    W = np.zeros((len(f), len(at)))
    rows = np.arange(len(f))
    W[rows, i] = 1.0 - w
    W[rows, i + 1] += w
    return W


def match_measured(
    measured: np.ndarray, arc_lengths: np.ndarray, plane_axes: Sequence[int] = IMAGE_PLANE_AXES
) -> np.ndarray:
    """The measured points matched to the segment end points at ``arc_lengths`` (N+1,).

    Returns (N+1, len(plane_axes)) image-plane coordinates: the projected measured
    polyline sampled at the fractions s_k / s_N (module docstring, "Matching").
    """
    s = np.asarray(arc_lengths, dtype=float)
    return resample_polyline(project(measured, plane_axes), s / s[-1])


@dataclass(frozen=True)
class StepErrors:
    """The Section IV-D errors of one step (m). ``point_errors[k-1]`` is segment end point k."""

    tip_error: float
    rms_error: float
    max_error: float
    point_errors: np.ndarray  # (N,) m, end points 1..N
    matched: np.ndarray  # (N+1, d) measured points matched to the end points, image plane
    predicted: np.ndarray  # (N+1, d) predicted end points, image plane

    @property
    def max_index(self) -> int:
        """Segment end point (1..N) of the largest error."""
        return int(np.argmax(self.point_errors)) + 1


def step_errors(
    measured: np.ndarray,
    predicted: np.ndarray,
    arc_lengths: np.ndarray,
    plane_axes: Sequence[int] = IMAGE_PLANE_AXES,
) -> StepErrors:
    """Errors of a predicted shape ``predicted`` (N+1, 3) (the model's segment end points,
    clamp to tip, m) against the picked points ``measured`` (K, 3), Section IV-D."""
    pred3 = np.asarray(predicted, dtype=float)
    s = np.asarray(arc_lengths, dtype=float)
    if pred3.shape != (len(s), 3):
        raise ValueError(f"predicted shape {pred3.shape} does not match {len(s)} arc lengths")
    matched = match_measured(measured, s, plane_axes)
    pred = project(pred3, plane_axes)
    distances = np.linalg.norm(matched - pred, axis=1)[1:]
    return StepErrors(
        tip_error=float(distances[-1]),
        rms_error=float(np.sqrt(np.mean(distances**2))),
        max_error=float(np.max(distances)),
        point_errors=distances,
        matched=matched,
        predicted=pred,
    )


def deflection(measured: np.ndarray, rest: np.ndarray, plane_axes: Sequence[int] = IMAGE_PLANE_AXES) -> float:
    """Lateral distance (m) of the measured tip from the rest step's measured tip (Fig. 17(a))."""
    a = project(np.asarray(measured)[-1:], plane_axes)[0]
    b = project(np.asarray(rest)[-1:], plane_axes)[0]
    return float(np.linalg.norm(a - b))


@dataclass(frozen=True)
class ErrorSummary:
    """Errors over several steps (m): the paper reports the maxima per case (Section V-C)."""

    steps: int
    max_tip: float
    mean_tip: float
    max_rms: float
    mean_rms: float
    max_point: float

    @staticmethod
    def of(errors: Sequence[StepErrors]) -> ErrorSummary:
        if not errors:
            raise ValueError("no steps to summarise")
        tip = np.array([e.tip_error for e in errors])
        rms = np.array([e.rms_error for e in errors])
        return ErrorSummary(
            steps=len(errors),
            max_tip=float(tip.max()),
            mean_tip=float(tip.mean()),
            max_rms=float(rms.max()),
            mean_rms=float(rms.mean()),
            max_point=float(max(e.max_error for e in errors)),
        )
