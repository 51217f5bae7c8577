"""The slice follower: the scanner's slice plan moved through each new target, and back to
the catheter when the images have lost it (no ROS).

What an MR-guided interventionalist does: the slices are put through the place the tip
is to go, so that the tip, once there, is inside every slab, where the images measure
it best. A fixed plan through the clamp (the paper's coronal slice, y = 0) sees a tip
sent 10 mm out of that plane only through the edge of its slab, or not at all; a
sagittal slice through the clamp (x = 0) never sees a tip at x = 50 mm. And when the
catheter is nowhere in the slices (it swung out of them, or the loop took it back to
rest), the interventionalist puts the slices back where the catheter should be.

The policy, stated once here, with its two modes (:class:`FollowMode`) and every
transition in :class:`SliceFollower`:

* **On a new target** (mode ``TARGET``), every slice of the plan is translated along its
  own normal so that its plane passes through the target (:func:`slice_through`). Its
  orientation, its in-plane field of view, its pixels and its thickness are kept. With
  the default plan that puts the coronal slice at the target's y and the sagittal slice
  at the target's x: two orthogonal planes through the target.
* **While the images track the catheter the plan holds.** It does not chase the tracked
  tip: the tip is measured in the plan's frame, and a plan that moved with each
  measurement would move with that measurement's error; each change of plan also has to
  reach the scanner and the tracker before the images it applies to.
* **The catheter lost** (mode ``SEARCHING``): when no image has been tracked for
  ``lost_after`` s since the last tracked one (or since the last change of plan), the
  plan is moved through the tip the model predicts for the currents the coils carry:
  where the catheter should be, whatever the loop is doing (on its way to the target,
  swinging, or taken back to rest by a recovery). Another ``lost_after`` without a
  tracked image moves it through the newest prediction again. A plan through the target
  can lose a catheter for good: the loop's recovery takes it back to rest, outside
  slices that move only on a new target, and then nothing is tracked again
  (docs/imaging_loop.md, "On the moving catheter").
* **Found again**: a tracked tip inside the slab of every slice of the plan through the
  target (within half of each one's thickness of its plane) returns the plan there
  (mode ``TARGET``); until then the searching plan holds.
* A plan within :attr:`SliceFollower.tolerance` of every plane of the one asked for asks
  for no change.

Times are in s on one clock (the caller's: a node's clock, a simulation's time); SI units
(m), base frame.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Sequence

import numpy as np

from magcath_ros.imaging.slices import Slice

#: m: a target this close to every plane of the plan changes nothing.
DEFAULT_TOLERANCE = 0.1e-3
#: s: no tracked image for this long, and the plan goes through the model's tip: 5 frames at
#: 5 Hz. The quasi-static loop on images is never that long untracked on its way to a target
#: (its rows of bench/results/closed_loop_images.md are the same with the search and without);
#: on the moving catheter 1.5 and 2 s did worse (docs/imaging_loop.md).
DEFAULT_LOST_AFTER = 1.0


class FollowMode(enum.Enum):
    """Where the plan goes through."""

    TARGET = "through the target"
    SEARCHING = "through the model's tip: the images lost the catheter"


def slice_through(plane: Slice, point: Sequence[float] | np.ndarray) -> Slice:
    """``plane`` translated along its normal so that it contains ``point`` (m, base frame);
    everything else of the slice kept."""
    offset = float(np.dot(np.asarray(point, dtype=float) - np.asarray(plane.origin), plane.normal))
    origin = np.asarray(plane.origin) + offset * plane.normal
    return dataclasses.replace(plane, origin=tuple(float(v) for v in origin))


def _point(position: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    point = np.asarray(position, dtype=float)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"{what} must be 3 finite numbers (m), got {position!r}")
    return point


def _offsets(plan: Sequence[Slice], point: np.ndarray) -> np.ndarray:
    """m: ``point``'s distance from each plane of ``plan``, along its normal."""
    return np.array([abs(float(np.dot(point - np.asarray(s.origin), s.normal))) for s in plan])


class SliceFollower:
    """The plan that follows the targets and searches for a lost catheter (module docstring),
    starting from ``plan``; ``lost_after`` (s) ``math.inf`` never searches."""

    def __init__(
        self, plan: Sequence[Slice], tolerance: float = DEFAULT_TOLERANCE, lost_after: float = DEFAULT_LOST_AFTER
    ) -> None:
        if not plan:
            raise ValueError("plan: the follower needs at least one slice to move")
        if not (math.isfinite(tolerance) and tolerance >= 0.0):
            raise ValueError(f"tolerance must be >= 0 m, got {tolerance!r}")
        if not lost_after > 0.0:
            raise ValueError(f"lost_after must be > 0 s (inf: never search), got {lost_after!r}")
        self.plan: tuple[Slice, ...] = tuple(plan)
        self.tolerance = tolerance
        self.lost_after = float(lost_after)
        self.mode = FollowMode.TARGET
        self.target: np.ndarray | None = None  # m: the last target
        self._since: float | None = None  # s: the last tracked image or change of plan (None: not yet)

    def on_plan(self, plan: Sequence[Slice]) -> None:
        """The scanner's plan as it now stands (the follower's own request applied, or another's);
        the mode, the target and the clock are kept."""
        if not plan:
            raise ValueError("plan: the follower needs at least one slice to move")
        self.plan = tuple(plan)

    def on_target(self, position: Sequence[float] | np.ndarray, t: float) -> tuple[Slice, ...] | None:
        """The plan through the new target ``position`` (m) at ``t`` (s), now :attr:`plan`;
        ``None`` when every plane is within :attr:`tolerance` of it already (no change)."""
        self.target = _point(position, "target position")
        self.mode = FollowMode.TARGET
        self._restart(t)  # the tip needs its time to get there
        return self._move(self.target_plan())

    def on_tracked(self, tip: Sequence[float] | np.ndarray, t: float) -> tuple[Slice, ...] | None:
        """An image tracked at ``t`` (s), its tip at ``tip`` (m). Searching, a tip inside every slab
        of the plan through the target returns the plan there (that plan); otherwise ``None``."""
        self._restart(t)
        if self.mode is not FollowMode.SEARCHING or self.target is None:
            return None
        target_plan = self.target_plan()
        half = np.array([s.thickness / 2.0 for s in target_plan])
        if np.any(_offsets(target_plan, _point(tip, "tracked tip")) >= half):
            return None
        self.mode = FollowMode.TARGET
        return self._move(target_plan)

    def lost(self, t: float) -> bool:
        """Whether at ``t`` (s) no image has been tracked for :attr:`lost_after` (the clock starts at
        the first call, target or tracked image)."""
        if self._since is None:
            self._since = t
        return t - self._since >= self.lost_after

    def search(self, predicted_tip: Sequence[float] | np.ndarray, t: float) -> tuple[Slice, ...] | None:
        """The catheter lost at ``t`` (s) (:meth:`lost`): the plan through ``predicted_tip`` (m), the
        model's tip for the currents the coils carry; ``None`` if the plan is through it already."""
        point = _point(predicted_tip, "predicted tip")
        self.mode = FollowMode.SEARCHING
        self._restart(t)
        return self._move(tuple(slice_through(s, point) for s in self.plan))

    def target_plan(self) -> tuple[Slice, ...]:
        """The plan through the last target (every slice of :attr:`plan` moved along its normal)."""
        assert self.target is not None
        return tuple(slice_through(s, self.target) for s in self.plan)

    def _restart(self, t: float) -> None:
        """The loss clock from ``t`` (s); never back (a frame delivered before a target may come after it)."""
        self._since = t if self._since is None else max(self._since, t)

    def _move(self, plan: tuple[Slice, ...]) -> tuple[Slice, ...] | None:
        shifts = [abs(float(np.dot(np.asarray(new.origin) - np.asarray(old.origin), old.normal)))
                  for new, old in zip(plan, self.plan, strict=True)]  # fmt: skip
        if max(shifts) <= self.tolerance:
            return None
        self.plan = plan
        return plan
