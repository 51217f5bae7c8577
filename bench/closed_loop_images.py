"""The closed loop on MR images (``bench/closed_loop.py --images``): the tracker's tip in place of the ideal sensor.

The workspace sweep of ``bench/closed_loop.py`` (the same targets, the default as-built
catheter, 5 Hz, latency 1 frame, the quasi-static simulator), closed three ways:

* on the ideal tip sensor (0.5 mm Gaussian noise per axis), as in ``closed_loop.md``;
* on images, one coronal slice: each frame rendered by the simulator's renderer
  (:class:`magcath_ros.control.scanner_images.ScannerImages`: 2.19 mm pixels, 128 x 128,
  5 mm thick, TE 5 ms, SNR 20) and tracked by :class:`magcath_ros.imaging.tracker.Tracker`
  on the nominal model (N = 27), as the tracker node does;
* on images, coronal and sagittal slices;

each plan on images twice: fixed through the clamp, and moved through each new target by
the slice follower (:class:`magcath_ros.control.slice_follower.SliceFollower`, as the
``slice_follower`` node does), the images from the next one on of the moved plan; and one
coronal slice following the target once more with the controller's ``use_covariance``: each
model-error update and the settle test weighed by the tracker's covariance per direction.

The controller is the same in all (its defaults: it assumes 0.5 mm of noise; ``use_covariance``
only in the row that says so).
Errors are true tip errors; "within 1 mm in <= 10 frames" is the issue's target (at
least 90 % of the targets). Also: the tracked tip's error against the truth over every
frame of the loop, in the coronal plane (x-z) and out of it (y), how often the tracker's
95 % region holds the truth there (the x-z covariance's ellipse; +-1.96 sigma of y), and
the frames the tracker could not track (not delivered to the controller). Writes
``closed_loop_images.md`` and prints it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections import Counter
from collections.abc import Sequence

import numpy as np

from bench.closed_loop import (
    AS_BUILT,
    DEFAULT,
    FIELD,
    MODEL_SEGMENTS,
    NOMINAL,
    SIM_SEGMENTS,
    _frames,
    _statuses,
    run_setting,
    summarise,
)
from bench.tracking import CHI2_2_95, Z_95
from magcath_ros.control import FeedbackConfig, FeedbackController, ScannerConfig, ScannerSim, TargetStep
from magcath_ros.control.feedback import SETTLED
from magcath_ros.control.loop import TargetRun, run_loop
from magcath_ros.control.scanner_images import ImagingConfig, ScannerImages, TrackedScanner
from magcath_ros.control.slice_follower import SliceFollower
from magcath_ros.imaging.slices import CORONAL, SAGITTAL, Slice
from magcath_ros.imaging.tracker import Tracker
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter

#: (name, plan, whether the slice follower moves the plan through each target, whether the
#: controller weighs each measurement by the tracker's covariance).
PLANS: tuple[tuple[str, tuple[Slice, ...], bool, bool], ...] = (
    ("images, coronal slice, fixed", (CORONAL,), False, False),
    ("images, coronal + sagittal, fixed", (CORONAL, SAGITTAL), False, False),
    ("images, coronal slice, following the target", (CORONAL,), True, False),
    ("images, coronal slice, following the target, weighed by the covariance", (CORONAL,), True, True),
    ("images, coronal + sagittal, following the target", (CORONAL, SAGITTAL), True, False),
)


class _AnnouncingController:
    """The controller, telling the scanner of each new target as the follower node hears it
    on the target topic (everything else is the controller's)."""

    def __init__(self, controller: FeedbackController, scanner: TrackedScanner) -> None:
        self._controller, self._scanner = controller, scanner

    def set_target(self, position: np.ndarray, direction: np.ndarray | None, t: float) -> None:
        self._scanner.set_target(position, t)
        return self._controller.set_target(position, direction, t)

    def __getattr__(self, name: str) -> object:
        return getattr(self._controller, name)


def run_on_images(
    targets: Sequence[TargetStep],
    seed: int,
    overrides: dict[str, float],
    plan: tuple[Slice, ...],
    follow: bool,
    use_covariance: bool = False,
) -> tuple[list[TargetRun], TrackedScanner]:
    """The closed loop through the renderer and the tracker, on the default setting's as-built
    catheter; with ``follow``, the slice follower moves the plan through each target; with
    ``use_covariance``, the controller weighs each measurement by the tracker's covariance."""
    as_built = DeflectionModel(load_catheter(AS_BUILT), SIM_SEGMENTS)
    sim = ScannerSim(as_built, ScannerConfig(field=FIELD, frame_rate=DEFAULT.frame_rate, seed=seed))
    nominal = load_catheter(NOMINAL)
    scanner = TrackedScanner(sim, ScannerImages(as_built, ImagingConfig(slices=plan, seed=seed)),
                             Tracker(DeflectionModel(nominal, MODEL_SEGMENTS), plan),
                             SliceFollower(plan) if follow else None)  # fmt: skip
    config = FeedbackConfig(
        feedback=True, stale_after=2.5 / sim.config.frame_rate, use_covariance=use_covariance, **overrides
    )
    controller = FeedbackController(InverseSolver(DeflectionModel(nominal, MODEL_SEGMENTS)), config)
    announcing = _AnnouncingController(controller, scanner)
    return run_loop(scanner, announcing, targets), scanner  # type: ignore[arg-type]


def _tracking_errors(scanner: TrackedScanner) -> tuple[np.ndarray, np.ndarray]:
    """m: the tracked tip's error in the coronal plane (x-z) and out of it (y), per tracked frame."""
    errors = np.array([np.asarray(r.tip) - f.true_tip for f, r in scanner.results]).reshape(-1, 3)
    return np.hypot(errors[:, 0], errors[:, 2]), np.abs(errors[:, 1])


def _coverage(scanner: TrackedScanner) -> tuple[float, float, float]:
    """Over the tracked frames: the share whose 95 % region holds the true tip in the coronal
    plane (the x-z covariance's ellipse, chi^2 with 2 degrees of freedom) and out of it
    (+-1.96 sigma of y), and the median sigma of y (m)."""
    inside, outside, sigma_y = [], [], []
    for frame, result in scanner.results:
        error = np.asarray(result.tip) - frame.true_tip
        cov = np.asarray(result.tip_covariance)
        in_plane, cov_in = error[[0, 2]], cov[np.ix_([0, 2], [0, 2])]
        inside.append(float(in_plane @ np.linalg.solve(cov_in, in_plane)) <= CHI2_2_95)
        outside.append(abs(error[1]) <= Z_95 * np.sqrt(cov[1, 1]))
        sigma_y.append(float(np.sqrt(cov[1, 1])))
    return float(np.mean(inside)), float(np.mean(outside)), float(np.median(sigma_y))


#: The final status of a loop settled only along the directions the tracker measures (``use_covariance``).
SETTLED_IN_PLANE = "settled in the image plane"


def _final_statuses(runs: Sequence[TargetRun]) -> Counter[str]:
    """The final statuses, a settled loop whose settle test left a direction unjudged (the
    covariance's: its reason says "in the measured directions") counted as ``SETTLED_IN_PLANE``."""
    return Counter(
        SETTLED_IN_PLANE if r.final.status == SETTLED and "in the measured directions" in r.final.reason
        else r.final.status
        for r in runs
        if r.final is not None
    )  # fmt: skip


def images_report(args: argparse.Namespace, targets: Sequence[TargetStep], overrides: dict[str, float]) -> str:
    """The loop on the ideal sensor and on images (module docstring); writes ``closed_loop_images.md``."""
    clock = time.perf_counter()
    ideal = summarise(run_setting(DEFAULT, targets, True, args.seed, overrides), DEFAULT.noise)
    rows: list[tuple[str, object, TrackedScanner | None]] = [("ideal tip sensor (0.5 mm noise)", ideal, None)]
    for name, plan, follow, use_covariance in PLANS:
        runs, scanner = run_on_images(targets, args.seed, overrides, plan, follow, use_covariance)
        summary = summarise(runs, DEFAULT.noise)
        rows.append((name, dataclasses.replace(summary, statuses=_final_statuses(runs)), scanner))
        print(f"{name}: done ({time.perf_counter() - clock:.0f} s)", flush=True)
    lines = [
        f"## The loop on images: {len(targets)} targets (target seed {args.target_seed}), {args.frames} frames each, "
        f"5 Hz, latency 1 frame, quasi-static simulator (seed {args.seed})",
        "",
        "| tip from | within 1 mm in <= 10 frames | frames to 1 mm (median / max) "
        "| steady-state error median / max (mm) | final status | 'settled' while > 2 mm off | frames not tracked |",
        "|---|---:|---|---|---|---:|---:|",
    ]
    for name, s, scanner in rows:
        untracked = "-" if scanner is None else str(sum(scanner.untracked.values()))
        lines.append(f"| {name} | {100 * s.met:.0f} % | {_frames(s.settle_1mm)} "
                     f"| {1e3 * np.median(s.steady):.2f} / {1e3 * s.steady.max():.2f} | {_statuses(s.statuses)} "
                     f"| {s.silent} | {untracked} |")  # fmt: skip
    lines += ["", "The tracked tip against the truth, every tracked frame of the loop:", "",
              "| tip from | frames | in plane median / p95 (mm) | out of plane (y) median / p95 (mm) "
              "| 95 % region holds the truth: in / out of plane (target 90-98 %) | median sigma of y (mm) |",
              "|---|---:|---|---|---|---:|"]  # fmt: skip
    for name, _s, scanner in rows[1:]:
        in_plane, out_of_plane = _tracking_errors(scanner)
        covered_in, covered_out, sigma_y = _coverage(scanner)
        lines.append(f"| {name} | {len(in_plane)} | {1e3 * np.median(in_plane):.2f} / "
                     f"{1e3 * np.percentile(in_plane, 95):.2f} | {1e3 * np.median(out_of_plane):.2f} / "
                     f"{1e3 * np.percentile(out_of_plane, 95):.2f} | {100 * covered_in:.0f} % / "
                     f"{100 * covered_out:.0f} % | {1e3 * sigma_y:.2f} |")  # fmt: skip
    lines += ["", "'settled' while > 2 mm off: the loop's final status is settled while the true steady-state "
              "error is above 2 mm (the measured tip, not the true one, is on the target); "
              f"'{SETTLED_IN_PLANE}' (counted there too): settled along the directions the tracker measures "
              "(use_covariance), its status saying that the direction out of the image plane is not "
              "judged."]  # fmt: skip
    reasons = {name: dict(scanner.untracked) for name, _s, scanner in rows[1:] if scanner.untracked}
    if reasons:
        lines += ["", f"Frames not tracked, by reason: {reasons}"]
    load = os.getloadavg()
    lines += ["", f"Wall time {time.perf_counter() - clock:.0f} s; load average {load[0]:.1f} "
              f"on {os.cpu_count()} cores (a shared machine)."]  # fmt: skip
    text = "\n".join(lines) + "\n"
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "closed_loop_images.md").write_text(text)
    print("\n" + text, flush=True)
    return text
