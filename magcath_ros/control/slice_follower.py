"""The slice follower: the scanner's slice plan moved through each new target (no ROS).

What an MR-guided interventionalist does: the slices are put through the place the tip
is to go, so that the tip, once there, is inside every slab, where the images measure
it best. A fixed plan through the clamp (the paper's coronal slice, y = 0) sees a tip
sent 10 mm out of that plane only through the edge of its slab, or not at all; a
sagittal slice through the clamp (x = 0) never sees a tip at x = 50 mm.

The policy, stated once here:

* **On a new target** (and only then), every slice of the plan is translated along its
  own normal so that its plane passes through the target (:func:`slice_through`). Its
  orientation, its in-plane field of view, its pixels and its thickness are kept. With
  the default plan that puts the coronal slice at the target's y and the sagittal slice
  at the target's x: two orthogonal planes through the target.
* **Between targets the plan holds.** It does not chase the tracked tip: the tip is
  measured in the plan's frame, and a plan that moved with each measurement would move
  with that measurement's error; each change of plan also has to reach the scanner and
  the tracker before the images it applies to.
* A target within :attr:`SliceFollower.tolerance` of every plane asks for no change.

SI units (m), base frame.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from magcath_ros.imaging.slices import Slice

#: m: a target this close to every plane of the plan changes nothing.
DEFAULT_TOLERANCE = 0.1e-3


def slice_through(plane: Slice, point: Sequence[float] | np.ndarray) -> Slice:
    """``plane`` translated along its normal so that it contains ``point`` (m, base frame);
    everything else of the slice kept."""
    offset = float(np.dot(np.asarray(point, dtype=float) - np.asarray(plane.origin), plane.normal))
    origin = np.asarray(plane.origin) + offset * plane.normal
    return dataclasses.replace(plane, origin=tuple(float(v) for v in origin))


class SliceFollower:
    """The plan that follows the targets (module docstring), starting from ``plan``."""

    def __init__(self, plan: Sequence[Slice], tolerance: float = DEFAULT_TOLERANCE) -> None:
        if not plan:
            raise ValueError("plan: the follower needs at least one slice to move")
        if not (math.isfinite(tolerance) and tolerance >= 0.0):
            raise ValueError(f"tolerance must be >= 0 m, got {tolerance!r}")
        self.plan: tuple[Slice, ...] = tuple(plan)
        self.tolerance = tolerance

    def on_target(self, position: Sequence[float] | np.ndarray) -> tuple[Slice, ...] | None:
        """The plan through the new target ``position`` (m), now :attr:`plan`; ``None``
        when every plane is within :attr:`tolerance` of it already (no change)."""
        point = np.asarray(position, dtype=float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"target position must be 3 finite numbers (m), got {position!r}")
        distances = [abs(float(np.dot(point - np.asarray(s.origin), s.normal))) for s in self.plan]
        if max(distances) <= self.tolerance:
            return None
        self.plan = tuple(slice_through(s, point) for s in self.plan)
        return self.plan
