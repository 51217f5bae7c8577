"""The simulated scanner: the catheter as built, its coil amplifiers and the tip tracking.

It stands in for the real set-up when closing the loop without a scanner at hand, and
runs in simulated time: the caller says what time it is.

* **The catheter** is its own :class:`~magcath_ros.model.DeflectionModel` (the as-built
  description, e.g. ``msg_config/prototype_as_built.yaml``, at a fine N), solved at
  every image from the last image's equilibrium (warm start), so that it follows its
  own branch of equilibria as the real catheter does.
* **The amplifiers** (:class:`Amplifiers`) clip each commanded current to its coil's
  limit and follow the command with a first-order lag (time constant
  ``current_time_constant``, s), exactly (piecewise-exponential) between commands.
* **The tracking** takes an image at ``first_frame + k / frame_rate`` (s), k = 0, 1,
  ...; the catheter in image k is the as-built equilibrium under the currents the
  amplifiers deliver at that instant. Its frame is delivered ``latency_frames`` frame
  periods later, stamped with the image time, with the tracked tip (Gaussian noise
  ``tracking_noise``, m, per axis) and optionally the centreline picked as in the
  sample sessions (:mod:`.tracking`).

* **The motion** (``dynamics``, off by default here; the node's parameter is on): the
  catheter moves in water between images (:class:`.moving_catheter.MovingCatheter`,
  steps of ``dynamics_step``, s) under the delivered currents, and image k shows it at
  its instant (its shape and frames, :attr:`TrackingFrame.true_rotations`, what an MR
  image of it is rendered from), or averaged over the ``acquisition_time`` (s) before it
  (a mean shape, which is not rendered). Off, image k is the quasi-static equilibrium
  described above.

Deterministic given ``seed``: the noise of image k comes from its own generator
(``[seed, k]``), so a run repeats exactly whatever else the caller does. No ROS.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from magcath_ros.control.moving_catheter import MovingCatheter
from magcath_ros.control.tracking import Picking, noisy_tip, points_at_even_arc
from magcath_ros.model import DeflectionModel, Solution


class Amplifiers:
    """The coil amplifiers: clip to each coil's limit, then a first-order lag.

    Between commands each output follows ``i(t) = c + (i(t0) - c) exp(-(t - t0) / tau)``
    towards the (clipped) command ``c`` given at ``t0``; ``tau = 0`` follows at once.
    Times are in s and never go back: an earlier time counts as the latest one seen.
    """

    def __init__(self, max_currents: Sequence[float] | np.ndarray, time_constant: float, start: float = 0.0) -> None:
        if not (math.isfinite(time_constant) and time_constant >= 0.0):
            raise ValueError(f"current_time_constant must be >= 0 s, got {time_constant!r}")
        self.max_currents = np.asarray(max_currents, dtype=float)
        self.time_constant = float(time_constant)
        self._command = np.zeros_like(self.max_currents)
        self._value = np.zeros_like(self.max_currents)  # the output at self._time
        self._time = float(start)

    def command(self, currents: Sequence[float] | np.ndarray, t: float) -> np.ndarray:
        """Command ``currents`` (A, coil order) at time ``t``; returns the clipped command."""
        c = np.asarray(currents, dtype=float)
        if c.shape != self.max_currents.shape or not np.all(np.isfinite(c)):
            raise ValueError(f"expected {len(self.max_currents)} finite currents (A), got {c.tolist()}")
        self._value = self.output(t)
        self._time = max(self._time, float(t))
        self._command = np.clip(c, -self.max_currents, self.max_currents)
        return self._command.copy()

    def output(self, t: float) -> np.ndarray:
        """The currents (A) the amplifiers deliver at time ``t`` (s)."""
        dt = max(0.0, float(t) - self._time)
        if self.time_constant == 0.0:
            return self._command.copy()
        decay = math.exp(-dt / self.time_constant)
        return self._command + (self._value - self._command) * decay

    @property
    def commanded(self) -> np.ndarray:
        """The last clipped command (A)."""
        return self._command.copy()


@dataclass(frozen=True)
class ScannerConfig:
    """The scanner's settings (SI units). Validated on construction, naming the bad field."""

    field: tuple[float, float, float] = (-3.0, 0.0, 0.0)  # T, base frame
    frame_rate: float = 5.0  # Hz, images per second
    latency_frames: int = 1  # frame periods from an image to its delivery
    tracking_noise: float = 5e-4  # m, standard deviation of the tracked tip, per axis
    current_time_constant: float = 0.02  # s, the amplifiers' first-order lag
    seed: int = 0
    measured_path: bool = True  # pick the centreline on each image too
    picking: Picking = dataclasses.field(default_factory=Picking)
    first_frame: float = 0.0  # s, time of image 0
    dynamics: bool = False  # the catheter moves (CatheterDynamics) instead of jumping to equilibrium
    dynamics_step: float = 0.01  # s, the integrator's step
    acquisition_time: float = 0.0  # s, the window an image averages the moving shape over (0: an instant)
    true_tip_rate: float = 50.0  # Hz, the true tip's samples while dynamics is on

    def __post_init__(self) -> None:
        b = np.asarray(self.field, dtype=float)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise ValueError(f"field must be 3 finite numbers (T), got {self.field!r}")
        if not (math.isfinite(self.frame_rate) and self.frame_rate > 0.0):
            raise ValueError(f"frame_rate must be > 0 Hz, got {self.frame_rate!r}")
        if isinstance(self.latency_frames, bool) or int(self.latency_frames) != self.latency_frames:
            raise ValueError(f"latency_frames must be an integer, got {self.latency_frames!r}")
        if self.latency_frames < 0:
            raise ValueError(f"latency_frames must be >= 0, got {self.latency_frames!r}")
        if not (math.isfinite(self.tracking_noise) and self.tracking_noise >= 0.0):
            raise ValueError(f"tracking_noise must be >= 0 m, got {self.tracking_noise!r}")
        if not (math.isfinite(self.current_time_constant) and self.current_time_constant >= 0.0):
            raise ValueError(f"current_time_constant must be >= 0 s, got {self.current_time_constant!r}")
        if not math.isfinite(self.first_frame):
            raise ValueError(f"first_frame must be finite (s), got {self.first_frame!r}")
        if not (math.isfinite(self.dynamics_step) and self.dynamics_step > 0.0):
            raise ValueError(f"dynamics_step must be > 0 s, got {self.dynamics_step!r}")
        if not (math.isfinite(self.acquisition_time) and self.acquisition_time >= 0.0):
            raise ValueError(f"acquisition_time must be >= 0 s, got {self.acquisition_time!r}")
        if not (math.isfinite(self.true_tip_rate) and self.true_tip_rate > 0.0):
            raise ValueError(f"true_tip_rate must be > 0 Hz, got {self.true_tip_rate!r}")

    @property
    def frame_period(self) -> float:
        """s between two images."""
        return 1.0 / self.frame_rate


@dataclass(frozen=True)
class TrackingFrame:
    """One image's tracking result (SI units, base frame).

    ``image_time`` (s) is when the image was taken (its stamp), ``delivery_time`` when
    the tracking delivers it. ``true_tip`` is the as-built catheter's tip in the image
    (for evaluation only: a real scanner does not know it), ``measured_tip`` the tracked
    one, ``measured_path`` the picked centreline (K, 3) or ``None``,
    ``measured_covariance`` the tracked tip's covariance (m^2, 3x3) or ``None`` (the ideal
    sensor gives none). ``currents`` (A)
    are what the amplifiers delivered at the image time. ``converged`` is False when the
    as-built catheter's solve failed: such a frame carries the last good shape and
    should not be published as a measurement. ``solution`` is the as-built equilibrium
    in the image (what an image of it is rendered from: :mod:`.scanner_images`); ``None``
    with ``dynamics`` (the moving catheter has no equilibrium). ``true_rotations`` (N+1, 3, 3)
    R_base_node are the frames of ``true_positions`` (with ``dynamics``, the moving catheter's
    at the image instant, what its image is rendered from), ``None`` when the shape is a mean
    over an ``acquisition_time`` window.
    """

    index: int
    image_time: float
    delivery_time: float
    true_tip: np.ndarray
    measured_tip: np.ndarray
    measured_path: np.ndarray | None
    true_positions: np.ndarray  # (N+1, 3) m, the as-built centreline in the image
    currents: np.ndarray
    converged: bool
    message: str = ""
    solution: Solution | None = None
    measured_covariance: np.ndarray | None = None
    true_rotations: np.ndarray | None = None


class ScannerSim:
    """The catheter as built, its amplifiers and its tip tracking, in simulated time.

    ``command(currents, t)`` sets the amplifiers' input; ``advance(t)`` takes every image
    due by ``t`` and returns the frames delivered by then (oldest first). Calls must not
    go back in time. ``model`` is the as-built catheter (its own description and N).
    """

    def __init__(self, model: DeflectionModel, config: ScannerConfig | None = None) -> None:
        self.model = model
        self.config = config or ScannerConfig()
        self.field = np.asarray(self.config.field, dtype=float)
        self.amplifiers = Amplifiers(model.max_currents, self.config.current_time_constant, self.config.first_frame)
        self._phase = self.config.picking.grid_phase(np.random.default_rng([self.config.seed, 2**31]))
        self._solution: Solution = model.solve(np.zeros(len(model.coil_names)), self.field)
        if not self._solution.converged:
            raise ValueError(f"the as-built catheter does not solve at rest: {self._solution.message}")
        self.moving: MovingCatheter | None = None
        if self.config.dynamics:
            config = self.config
            self.moving = MovingCatheter(
                model, self.field, self.amplifiers.output, step=config.dynamics_step, start=config.first_frame,
                window=config.acquisition_time, sample_period=1.0 / config.true_tip_rate,
            )  # fmt: skip
        self._next_image = 0
        self._in_flight: deque[TrackingFrame] = deque()
        self.frames_taken = 0
        self.failed_solves = 0

    @property
    def coil_names(self) -> tuple[str, ...]:
        return self.model.coil_names

    def image_time(self, index: int) -> float:
        """s: when image ``index`` is taken."""
        return self.config.first_frame + index * self.config.frame_period

    @property
    def next_image_time(self) -> float:
        return self.image_time(self._next_image)

    def true_tips(self) -> list[tuple[float, np.ndarray]]:
        """With ``dynamics``: the moving catheter's tips (t in s, m) at ``true_tip_rate`` since
        the last call, oldest first (for evaluation only); without, none."""
        return self.moving.take_samples() if self.moving is not None else []

    @property
    def solution(self) -> Solution:
        """The as-built equilibrium of the latest image (the rest shape before any); with
        ``dynamics`` the rest shape only (the moving shape is :attr:`moving`'s)."""
        return self._solution

    def command(self, currents: Sequence[float] | np.ndarray, t: float) -> np.ndarray:
        """Command the amplifiers at ``t`` (s); returns the clipped command (A).

        Images due at or before ``t`` are taken first, with the currents before this command.
        """
        self._take_images(t)
        if self.moving is not None:
            self.moving.advance_to(t)  # the motion up to now, under the currents before this command
        return self.amplifiers.command(currents, t)

    def applied_currents(self, t: float) -> np.ndarray:
        """The currents (A) the amplifiers deliver at ``t`` (s)."""
        return self.amplifiers.output(t)

    def advance(self, t: float) -> list[TrackingFrame]:
        """Take the images due by ``t`` (s); the frames delivered by ``t``, oldest first."""
        self._take_images(t)
        if self.moving is not None:
            self.moving.advance_to(t)
        delivered = []
        while self._in_flight and self._in_flight[0].delivery_time <= t + 1e-12:
            delivered.append(self._in_flight.popleft())
        return delivered

    def _take_images(self, t: float) -> None:
        while self.next_image_time <= t + 1e-12:
            self._in_flight.append(self._image(self._next_image))
            self._next_image += 1

    def _image(self, index: int) -> TrackingFrame:
        config = self.config
        t_image = self.image_time(index)
        currents = self.amplifiers.output(t_image)
        if self.moving is not None:
            moving = self.moving.shape(t_image, config.acquisition_time)
            positions, converged, message = moving.positions, moving.converged, moving.message
            rotations = moving.rotations
        else:
            solution = self.model.solve(currents, self.field, initial=self._solution)
            converged, message = solution.converged, solution.message
            if converged:
                self._solution = solution
            else:
                self.failed_solves += 1
            positions, rotations = self._solution.positions, self._solution.rotations
        rng = np.random.default_rng([config.seed, index])
        path = None
        if config.measured_path:
            true_points = points_at_even_arc(positions, self.model.arc_lengths, config.picking.picks)
            path = config.picking.pick(true_points, np.random.default_rng([config.seed, index, 1]), self._phase)
        self.frames_taken += 1
        return TrackingFrame(
            index=index,
            image_time=t_image,
            delivery_time=t_image + config.latency_frames * config.frame_period,
            true_tip=positions[-1].copy(),
            measured_tip=noisy_tip(positions[-1], config.tracking_noise, rng),
            measured_path=path,
            true_positions=positions.copy(),
            currents=currents,
            converged=converged,
            message=message,
            solution=None if self.moving is not None else self._solution,
            true_rotations=None if rotations is None else np.array(rotations, dtype=float),
        )
