"""The closed loop offline: the simulated scanner and the controller in simulated time, no ROS.

:func:`run_loop` plays a list of targets through a :class:`~.scanner.ScannerSim` and a
:class:`~.feedback.FeedbackController` as the nodes would run them: the controller steps
every ``control_period`` s (the node's timer), each delivered frame is handed to it as
a measurement when it arrives, and each command goes to the amplifiers at once. The
controller's compute time is not simulated. Each target is set half a frame period after
an image.

:func:`settle_frame` and :class:`TargetRun` give the figures of ``bench/closed_loop.py``:
the true tip error (which only a simulation knows) against frames since the target.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from magcath_ros.control.feedback import FeedbackController, LoopState, TipMeasurement
from magcath_ros.control.scanner import ScannerSim, TrackingFrame
from magcath_ros.control.targets import TargetStep


@dataclass(frozen=True)
class FrameRecord:
    """One image and what the loop made of it (SI units, base frame)."""

    frame: TrackingFrame
    verdict: str  # the controller's verdict on it ("" if not delivered within the run)
    status: str  # the loop's status once it was handled


@dataclass
class TargetRun:
    """One target of a run: its images (the first taken after the target was set) and the final state."""

    target: TargetStep
    start: float  # s, when the target was set
    frames: list[FrameRecord] = field(default_factory=list)
    final: LoopState | None = None
    commands: int = 0
    limit_hits: int = 0  # commands with a current at its limit
    max_rate: float = 0.0  # A/s, the fastest change of any current between two commands

    @property
    def true_errors(self) -> np.ndarray:
        """m: the as-built tip's distance from the target in each image."""
        return np.array([np.linalg.norm(r.frame.true_tip - self.target.position) for r in self.frames])

    @property
    def measured_errors(self) -> np.ndarray:
        """m: the tracked tip's distance from the target in each image."""
        return np.array([np.linalg.norm(r.frame.measured_tip - self.target.position) for r in self.frames])

    def steady_error(self, frames: int = 5) -> float:
        """m: the mean true error over the last ``frames`` images."""
        return float(np.mean(self.true_errors[-frames:]))


def settle_frame(errors: np.ndarray, threshold: float) -> int | None:
    """The first frame from which every error is within ``threshold``; ``None`` if the last is not."""
    outside = np.flatnonzero(np.asarray(errors) > threshold)
    if len(outside) == 0:
        return 0
    last = int(outside[-1]) + 1
    return last if last < len(errors) else None


def run_loop(
    sim: ScannerSim,
    controller: FeedbackController,
    targets: Sequence[TargetStep],
    control_period: float = 0.01,
    observe: Callable[[float], None] | None = None,
) -> list[TargetRun]:
    """Play ``targets`` (each held for its dwell) through the loop; one :class:`TargetRun` each.
    ``observe(t)``, if given, is called at every control step after the command (e.g. to sample
    a moving simulator's true tip)."""
    if not (math.isfinite(control_period) and control_period > 0.0):
        raise ValueError(f"control_period must be > 0 s, got {control_period!r}")
    period = sim.config.frame_period
    t0 = sim.next_image_time + 0.5 * period
    controller.set_field(sim.field)
    runs: list[TargetRun] = []
    records: list[FrameRecord] = []
    frame_id = controller.config.base_frame
    last_command: tuple[float, np.ndarray] | None = None
    tick = 0
    for target in targets:
        t = t0 + tick * control_period
        controller.set_target(target.position, target.direction, t)
        run = TargetRun(target=target, start=t)
        runs.append(run)
        end = t + target.dwell
        while t < end - 1e-9:
            for frame in sim.advance(t):
                measurement = TipMeasurement(frame.measured_tip, frame.image_time, frame_id, frame.measured_covariance)
                verdict = controller.add_measurement(measurement, t)
                records.append(FrameRecord(frame, verdict.kind, controller.state(t).status))
            command = controller.step(t)
            if command is not None:
                sim.command(command, t)
                run.commands += 1
                run.limit_hits += int(np.any(np.abs(command) >= controller.max_currents * (1.0 - 1e-9)))
                if last_command is not None and t > last_command[0]:
                    rate = float(np.max(np.abs(command - last_command[1]))) / (t - last_command[0])
                    run.max_rate = max(run.max_rate, rate)
                last_command = (t, command)
            if observe is not None:
                observe(t)
            tick += 1
            t = t0 + tick * control_period
        run.final = controller.state(t)
    # Each image belongs to the target in force when it was taken.
    starts = [run.start for run in runs]
    for record in records:
        k = int(np.searchsorted(starts, record.frame.image_time, side="right")) - 1
        if k >= 0:
            runs[k].frames.append(record)
    return runs
