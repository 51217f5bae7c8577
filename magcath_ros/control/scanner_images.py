"""The simulated scanner's MR images, and the loop closed on what a tracker finds in them.

* :class:`ScannerImages` renders, for a frame of :class:`~.scanner.ScannerSim`, one
  magnitude image per planned slice (:func:`magcath_ros.imaging.render.render`): the
  as-built shape in the image and the currents the amplifiers delivered at its
  acquisition instant, at echo time ``echo_time`` and signal-to-noise ratio ``snr``.
  The quasi-static simulator's shape is its equilibrium (``frame.solution``); the moving
  catheter's (``dynamics``) is its state at the acquisition instant, the coils placed
  and turned with that state's frames (``frame.true_rotations``). An image averaged over
  an acquisition window (``acquisition_time`` > 0) is not rendered: the signal of a
  moving catheter is the k-space average over the window, which a mean shape does not
  give (``ValueError``).
  The noise of slice j in image k comes from its own generator (``[seed, k, 2, j]``),
  so a run repeats exactly. The plan can change during a run (:meth:`ScannerImages.replan`,
  e.g. by :class:`~.slice_follower.SliceFollower`): each image is of the plan in force at
  its acquisition time.
* :class:`TrackedScanner` is a :class:`~.scanner.ScannerSim` whose frames carry the
  tip that :class:`magcath_ros.imaging.tracker.Tracker` finds in those images instead
  of the ideal tip sensor's: the closed loop offline on images
  (:func:`magcath_ros.control.loop.run_loop`, ``bench/closed_loop.py --images``). A
  frame the tracker cannot track is not delivered (the node publishes nothing for it
  either) and is counted. With a follower, a new target (:meth:`TrackedScanner.set_target`)
  moves the plan from the next image on, and the tracker joins each image's plan; an image
  not tracked for the follower's ``lost_after`` moves it through the nominal model's tip
  under the delivered currents (the follower's search), a tracked one may move it back.

SI units, base frame. No ROS.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from magcath_ros.control.scanner import ScannerSim, TrackingFrame
from magcath_ros.imaging.render import ECHO_TIME, SNR, Scene, render, scene_from_pose, scene_from_solution
from magcath_ros.imaging.slices import CORONAL, DEFAULT_SHAPE, Slice
from magcath_ros.model import DeflectionModel, Solution

if TYPE_CHECKING:
    from magcath_ros.control.slice_follower import SliceFollower
    from magcath_ros.imaging.tracker import Tracker, TrackResult


@dataclass(frozen=True)
class ImagingConfig:
    """What the simulated scanner images (SI). Validated on construction, naming the bad field."""

    slices: tuple[Slice, ...] = (CORONAL,)
    shape: tuple[int, int] = DEFAULT_SHAPE  # rows, columns of every image
    echo_time: float = ECHO_TIME  # s, ASSUMPTION (the paper gives none)
    snr: float = SNR  # water signal / noise per channel, ASSUMPTION
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.slices:
            raise ValueError("slices: the plan needs at least one slice")
        ids = [s.frame_id for s in self.slices]
        if len(set(ids)) != len(ids):
            raise ValueError(f"slices: frame_ids repeat: {ids}")
        if len(self.shape) != 2 or any(int(n) != n or n < 8 for n in self.shape):
            raise ValueError(f"image_shape must be two integers >= 8 (rows, columns), got {list(self.shape)}")
        if not (math.isfinite(self.echo_time) and self.echo_time > 0.0):
            raise ValueError(f"echo_time must be > 0 s, got {self.echo_time!r}")
        if not (math.isfinite(self.snr) and self.snr > 0.0):
            raise ValueError(f"snr must be > 0, got {self.snr!r}")


class ScannerImages:
    """The images of each frame (module docstring); ``model`` is the as-built catheter."""

    def __init__(self, model: DeflectionModel, config: ImagingConfig | None = None) -> None:
        self.model = model
        self.config = config or ImagingConfig()
        self._plans: list[tuple[float, tuple[Slice, ...]]] = [(-math.inf, self.config.slices)]

    def replan(self, slices: Sequence[Slice], from_time: float) -> tuple[Slice, ...]:
        """Image ``slices`` from ``from_time`` (s, an acquisition time) on; the plan, validated
        as the configuration's (``ValueError`` naming the bad field). A plan may not start
        before the last one did."""
        plan = dataclasses.replace(self.config, slices=tuple(slices)).slices
        if not (math.isfinite(from_time) and from_time >= self._plans[-1][0]):
            raise ValueError(f"from_time {from_time!r} s: not finite or before the last plan's start")
        self._plans.append((float(from_time), plan))
        return plan

    @property
    def plan(self) -> tuple[Slice, ...]:
        """The latest plan (of the images from its start on)."""
        return self._plans[-1][1]

    def plan_at(self, t: float) -> tuple[Slice, ...]:
        """The plan of an image acquired at ``t`` (s): the last one started at or before it."""
        k = bisect.bisect_right([start for start, _ in self._plans], t + 1e-12) - 1
        return self._plans[max(k, 0)][1]

    def images(self, frame: TrackingFrame, field: Sequence[float] | np.ndarray | None = None) -> dict[str, np.ndarray]:
        """frame_id -> the slice's image (float32, rows x columns) of ``frame``, in the plan of
        its time. ``field`` (T, base frame) is needed for a frame of the moving catheter,
        which carries no equilibrium (whose own field the quasi-static frames use)."""
        plan = self.plan_at(frame.image_time)
        if frame.solution is not None:
            return self.images_of(frame.solution, frame.index, plan)
        if frame.true_rotations is None:
            raise ValueError(
                f"frame {frame.index} is a mean shape over an acquisition window: not rendered"
                " (the moving catheter is rendered at an instant: acquisition_time 0)"
            )
        if field is None:
            raise ValueError(f"frame {frame.index} of the moving catheter: images() needs the field")
        config = self.config
        scene = scene_from_pose(self.model, frame.true_positions, frame.true_rotations, frame.currents, field,
                                config.echo_time, config.snr)  # fmt: skip
        return self._render(scene, frame.index, plan)

    def images_of(self, solution: Solution, index: int, slices: Sequence[Slice] | None = None) -> dict[str, np.ndarray]:
        """frame_id -> image of the as-built ``solution`` (its currents and field) as image
        ``index``, in ``slices`` (default: the configured plan)."""
        config = self.config
        return self._render(scene_from_solution(self.model, solution, config.echo_time, config.snr), index, slices)

    def _render(self, scene: Scene, index: int, slices: Sequence[Slice] | None) -> dict[str, np.ndarray]:
        config = self.config
        return {
            s.frame_id: render(s, config.shape, scene, np.random.default_rng([config.seed, index, 2, j]))
            for j, s in enumerate(config.slices if slices is None else slices)
        }


class TrackedScanner:
    """A :class:`ScannerSim` whose delivered frames carry the tracked tip (module docstring).

    It has what :func:`magcath_ros.control.loop.run_loop` uses of a scanner: ``command``,
    ``advance``, ``field``, ``config``, ``next_image_time``. ``tracker`` works on the
    nominal model, as the tracker node does.
    """

    def __init__(
        self, sim: ScannerSim, images: ScannerImages, tracker: Tracker, follower: SliceFollower | None = None
    ) -> None:
        self.sim, self.imager, self.tracker, self.follower = sim, images, tracker, follower
        self.config, self.field = sim.config, sim.field
        self.untracked: Counter[str] = Counter()
        self.results: list[tuple[TrackingFrame, TrackResult]] = []  # every tracked frame, the truth beside it

    @property
    def next_image_time(self) -> float:
        return self.sim.next_image_time

    def command(self, currents: Sequence[float] | np.ndarray, t: float) -> np.ndarray:
        return self.sim.command(currents, t)

    def set_target(self, position: Sequence[float] | np.ndarray, t: float) -> None:
        """A new target at ``t`` (s): with a follower, the images acquired after ``t`` are of
        its plan through ``position`` (m)."""
        if self.follower is not None:
            self._replan(self.follower.on_target(position, t), t)

    def _replan(self, plan: tuple[Slice, ...] | None, t: float) -> None:
        if plan is not None:
            self.imager.replan(plan, t)

    def _search(self, frame: TrackingFrame, delivered: float, t: float) -> None:
        """No image tracked for the follower's ``lost_after`` by ``delivered`` (s, this frame's delivery):
        the plan, for the images acquired after ``t`` (s, now), through the nominal model's tip under
        the frame's delivered currents, as the model node predicts it for the follower node."""
        assert self.follower is not None
        predicted = self.tracker.model.solve(frame.currents, self.field, enforce_limits=False)
        if predicted.converged:
            self._replan(self.follower.search(predicted.tip_position, delivered), t)

    def advance(self, t: float) -> list[TrackingFrame]:
        """The frames delivered by ``t`` that the tracker could track, their tips the tracked ones."""
        delivered = []
        for frame in self.sim.advance(t):
            if not frame.converged:
                self.untracked["the simulated catheter did not converge"] += 1
                continue
            plan = self.imager.plan_at(frame.image_time)
            if any(self.tracker.slices.get(s.frame_id) != s for s in plan):
                self.tracker.join_plan(plan)
            result = self.tracker.track(self.imager.images(frame, self.field), frame.currents, self.field)
            if not result.ok or not np.all(np.isfinite(result.tip)):
                self.untracked[result.reason or "non-finite tip"] += 1
                if self.follower is not None and self.follower.lost(frame.delivery_time):
                    self._search(frame, frame.delivery_time, t)
                continue
            self.results.append((frame, result))
            if self.follower is not None:
                self._replan(self.follower.on_tracked(result.tip, frame.delivery_time), t)
            path = np.asarray(result.path, dtype=float).reshape(-1, 3)
            covariance = np.asarray(result.tip_covariance, dtype=float)
            delivered.append(dataclasses.replace(frame, measured_tip=np.asarray(result.tip, float), measured_path=path,
                                                 measured_covariance=covariance))  # fmt: skip
        return delivered
