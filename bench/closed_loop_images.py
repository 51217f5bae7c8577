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
model-error update and the settle test weighed by the tracker's covariance per direction; and
once more with the tracker fitting the voids' pixels too (``TrackerSettings.void_pattern``).

The controller is the same in all (its defaults: it assumes 0.5 mm of noise; ``use_covariance``
only in the row that says so).
Errors are true tip errors; "within 1 mm in <= 10 frames" is the issue's target (at
least 90 % of the targets). Also: the tracked tip's error against the truth over every
frame of the loop, in the coronal plane (x-z) and out of it (y), how often the tracker's
95 % region holds the truth there (the x-z covariance's ellipse; +-1.96 sigma of y), and
the frames the tracker could not track (not delivered to the controller).

**On the moving catheter**, in the same run (a section of its own): the as-built catheter
integrated in water between images (``ScannerConfig(dynamics=True)``, N = 27 as in
``closed_loop_dynamic.md``, steps of 10 ms), each image rendered from its state at the
acquisition instant (``acquisition_time`` 0), closed with today's controller, the dynamic
bench's after controller, and that controller damping the swing through the currents in
place of its shaping (:data:`DAMPING`), each on the ideal tip sensor and on images of coronal
+ sagittal slices following the target, and the last two on one coronal slice following the
target with the tracker fitting the voids' pixels too, on the first ``--dynamic-targets``
targets (0: all).
Within 1 mm is judged on the true tip twice: at the image times (as the quasi-static rows)
and sampled at 50 Hz (the swing between images counts); a target during which a step of the
motion failed is void (counted, not judged).

Writes ``closed_loop_images.md`` and prints it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from bench.closed_loop import (
    AS_BUILT,
    DEFAULT,
    FIELD,
    MODEL_SEGMENTS,
    NOMINAL,
    SETTLE_WITHIN,
    SIM_SEGMENTS,
    Summary,
    _frames,
    _statuses,
    run_setting,
    summarise,
)
from bench.closed_loop_dynamic import (
    AFTER,
    DAMPING,
    SAMPLE_PERIOD,
    DynamicRun,
    DynamicSummary,
    _median_max,
    dynamic_runs,
    summarise_dynamic,
)
from bench.tracking import CHI2_2_95, Z_95
from magcath_ros.control import FeedbackConfig, FeedbackController, ScannerConfig, ScannerSim, TargetStep
from magcath_ros.control.feedback import SETTLED
from magcath_ros.control.loop import TargetRun, run_loop
from magcath_ros.control.scanner_images import ImagingConfig, ScannerImages, TrackedScanner
from magcath_ros.control.slice_follower import SliceFollower
from magcath_ros.imaging.slices import CORONAL, SAGITTAL, Slice
from magcath_ros.imaging.tracker import Tracker, TrackerSettings
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
from magcath_ros.model.dynamics import CatheterDynamics

#: (name, plan, whether the slice follower moves the plan through each target, whether the
#: controller weighs each measurement by the tracker's covariance, whether the tracker fits the
#: voids' pixels too: ``TrackerSettings.void_pattern``).
PLANS: tuple[tuple[str, tuple[Slice, ...], bool, bool, bool], ...] = (
    ("images, coronal slice, fixed", (CORONAL,), False, False, False),
    ("images, coronal + sagittal, fixed", (CORONAL, SAGITTAL), False, False, False),
    ("images, coronal slice, following the target", (CORONAL,), True, False, False),
    ("images, coronal slice, following the target, weighed by the covariance", (CORONAL,), True, True, False),
    ("images, coronal slice, following the target, the voids' pixels", (CORONAL,), True, False, True),
    ("images, coronal + sagittal, following the target", (CORONAL, SAGITTAL), True, False, False),
)


#: The rows on the moving catheter (its motion integrated in water, each image at its acquisition instant).
MOVING_IDEAL = "moving catheter: ideal tip sensor (0.5 mm noise)"
MOVING_IMAGES = "moving catheter: images, coronal + sagittal, following the target"
#: One coronal slice following the target, the tracker fitting the voids' pixels (``void_pattern``).
MOVING_PIXELS = "moving catheter: images, coronal slice, following the target, the voids' pixels"
#: The same two on the moving catheter's controller (bench/closed_loop_dynamic.py's after).
AFTER_SUFFIX = ", the dynamic bench's after controller"
#: The after controller with the swing damped through the currents in place of the shaping, and a model
#: error believed to drift less: bench/closed_loop_dynamic.py's DAMPED (:data:`DAMPING` on top of its AFTER).
DAMPED_SUFFIX = ", the after controller damping the swing instead of shaping"
DYNAMIC_SEGMENTS = 27  # N of the moving catheter, as bench/closed_loop_dynamic.md's
WITHIN_S_IMAGES = SETTLE_WITHIN / DEFAULT.frame_rate  # s: the 10 frames of the target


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
    void_pattern: bool = False,
) -> tuple[list[TargetRun], TrackedScanner]:
    """The closed loop through the renderer and the tracker, on the default setting's as-built
    catheter; with ``follow``, the slice follower moves the plan through each target; with
    ``use_covariance``, the controller weighs each measurement by the tracker's covariance; with
    ``void_pattern``, the tracker fits the voids' pixels too."""
    as_built = DeflectionModel(load_catheter(AS_BUILT), SIM_SEGMENTS)
    sim = ScannerSim(as_built, ScannerConfig(field=FIELD, frame_rate=DEFAULT.frame_rate, seed=seed))
    scanner = _tracked(sim, as_built, plan, seed, follow, void_pattern)
    controller = _controller(overrides, use_covariance)
    return run_loop(scanner, _AnnouncingController(controller, scanner), targets), scanner  # type: ignore[arg-type]


def _tracked(
    sim: ScannerSim,
    as_built: DeflectionModel,
    plan: tuple[Slice, ...],
    seed: int,
    follow: bool,
    void_pattern: bool = False,
) -> TrackedScanner:
    nominal = DeflectionModel(load_catheter(NOMINAL), MODEL_SEGMENTS)
    tracker = Tracker(nominal, plan, TrackerSettings(void_pattern=void_pattern))
    return TrackedScanner(sim, ScannerImages(as_built, ImagingConfig(slices=plan, seed=seed)), tracker,
                          SliceFollower(plan) if follow else None)  # fmt: skip


def _controller(overrides: dict[str, float], use_covariance: bool = False, after: bool = False) -> FeedbackController:
    """Today's controller (its defaults, as the quasi-static sweep's) on the nominal model; with ``after``
    the dynamic bench's after controller (:data:`bench.closed_loop_dynamic.AFTER`, on the nominal dynamics)."""
    settings = {**(AFTER if after else {}), **overrides}
    config = FeedbackConfig(
        feedback=True, stale_after=2.5 / DEFAULT.frame_rate, use_covariance=use_covariance, **settings
    )
    nominal = DeflectionModel(load_catheter(NOMINAL), MODEL_SEGMENTS)
    return FeedbackController(InverseSolver(nominal), config, CatheterDynamics(nominal) if after else None)


def run_dynamic_on_images(
    targets: Sequence[TargetStep],
    seed: int,
    overrides: dict[str, float],
    plan: tuple[Slice, ...] | None,
    after: bool = False,
    void_pattern: bool = False,
) -> tuple[list[DynamicRun], TrackedScanner | None]:
    """The closed loop on the moving as-built catheter (``DYNAMIC_SEGMENTS``, the true tip at 50 Hz):
    on the ideal tip sensor (``plan`` None) or on the images of ``plan``, the slice follower moving
    it through each target (with ``void_pattern`` the tracker fitting the voids' pixels too); today's
    controller, or with ``after`` the dynamic bench's after one."""
    as_built = DeflectionModel(load_catheter(AS_BUILT), DYNAMIC_SEGMENTS)
    sim = ScannerSim(as_built, ScannerConfig(field=FIELD, frame_rate=DEFAULT.frame_rate, seed=seed, dynamics=True,
                                             true_tip_rate=1.0 / SAMPLE_PERIOD))  # fmt: skip
    controller = _controller(overrides, after=after)
    samples: list[tuple[float, np.ndarray, np.ndarray]] = []
    failures: list[float] = []  # s: when a step of the moving catheter failed

    def observe(t: float) -> None:
        samples.extend((ts, tip, sim.applied_currents(ts)) for ts, tip in sim.true_tips())
        failures.extend([t] * (sim.moving.failed_steps - len(failures)))

    if plan is None:
        return dynamic_runs(as_built, run_loop(sim, controller, targets, observe=observe), samples, failures), None
    scanner = _tracked(sim, as_built, plan, seed, True, void_pattern)
    runs = run_loop(scanner, _AnnouncingController(controller, scanner), targets, observe=observe)  # type: ignore[arg-type]
    return dynamic_runs(as_built, runs, samples, failures), scanner


@dataclass
class Row:
    """One row's figures, as a worker process hands them back."""

    name: str
    summary: Summary  # over the judged targets (on the moving catheter: not the void ones)
    untracked: dict[str, int] | None  # frames not tracked, by reason; None: the ideal sensor
    errors: np.ndarray  # (K, 3) m: tracked tip - true tip, every tracked frame
    covariances: np.ndarray  # (K, 3, 3) m^2: the tracker's
    dynamic: DynamicSummary | None = None  # on the moving catheter
    within_2s: float = 0.0  # on the moving catheter: share within 1 mm of the 50 Hz true tip in <= 2 s
    #: on the moving catheter, per target: its position (m), frames to 1 mm, images tracked, final status ("void")
    per_target: list[tuple[np.ndarray, int | None, int, str]] = dataclasses.field(default_factory=list)


def _row(name: str, runs: Sequence[TargetRun], scanner: TrackedScanner | None, dynamic=None) -> Row:
    judged = [r.run for r in dynamic if not r.void] if dynamic is not None else runs
    summary = summarise(judged, DEFAULT.noise)
    if scanner is not None:
        summary = dataclasses.replace(summary, statuses=_final_statuses(judged))
    results = scanner.results if scanner is not None else []
    errors = np.array([np.asarray(r.tip) - f.true_tip for f, r in results]).reshape(-1, 3)
    covariances = np.array([np.asarray(r.tip_covariance, dtype=float) for _f, r in results]).reshape(-1, 3, 3)
    untracked = None if scanner is None else dict(scanner.untracked)
    if dynamic is None:
        return Row(name, summary, untracked, errors, covariances)
    moving = summarise_dynamic(dynamic)
    within = float(np.mean([s is not None and s <= WITHIN_S_IMAGES for s in moving.seconds]))
    frames_to_1mm = iter(summary.settle_1mm)  # of the judged targets, in order
    per_target = [(d.run.target.position, None, len(d.run.frames), "void") if d.void else
                  (d.run.target.position, next(frames_to_1mm), len(d.run.frames),
                   d.run.final.status if d.run.final else "")
                  for d in dynamic]  # fmt: skip
    return Row(name, summary, untracked, errors, covariances, moving, within, per_target)


def _task(job: tuple) -> Row:
    """One row in a worker process (:data:`PLANS`' rows, the ideal sensor, the moving catheter's)."""
    kind, name, targets, seed, overrides, *rest = job
    if kind == "ideal":
        return _row(name, run_setting(DEFAULT, targets, True, seed, overrides), None)
    if kind == "images":
        plan, follow, use_covariance, void_pattern = rest
        runs, scanner = run_on_images(targets, seed, overrides, plan, follow, use_covariance, void_pattern)
        return _row(name, runs, scanner)
    plan, after, void_pattern = rest
    dynamic, scanner = run_dynamic_on_images(targets, seed, overrides, plan, after, void_pattern)
    return _row(name, [d.run for d in dynamic], scanner, dynamic)


def _tracking_errors(row: Row) -> tuple[np.ndarray, np.ndarray]:
    """m: the tracked tip's error in the coronal plane (x-z) and out of it (y), per tracked frame."""
    return np.hypot(row.errors[:, 0], row.errors[:, 2]), np.abs(row.errors[:, 1])


def _coverage(row: Row) -> tuple[float, float, float]:
    """Over the tracked frames: the share whose 95 % region holds the true tip in the coronal
    plane (the x-z covariance's ellipse, chi^2 with 2 degrees of freedom) and out of it
    (+-1.96 sigma of y), and the median sigma of y (m)."""
    inside, outside, sigma_y = [], [], []
    for error, cov in zip(row.errors, row.covariances, strict=True):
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
    """The loop on the ideal sensor and on images, quasi-static and moving (module docstring), the rows
    spread over ``args.jobs`` processes; writes ``closed_loop_images.md``."""
    clock = time.perf_counter()
    moving_targets = list(targets[: args.dynamic_targets] if args.dynamic_targets > 0 else targets)
    common = (args.seed, overrides)
    damped = (args.seed, {**overrides, **DAMPING})  # the after controller damping the swing
    jobs = [  # the longest first
        ("dynamic", MOVING_IMAGES + DAMPED_SUFFIX, moving_targets, *damped, (CORONAL, SAGITTAL), True, False),
        ("dynamic", MOVING_PIXELS + DAMPED_SUFFIX, moving_targets, *damped, (CORONAL,), True, True),
        ("dynamic", MOVING_PIXELS + AFTER_SUFFIX, moving_targets, *common, (CORONAL,), True, True),
        ("dynamic", MOVING_IMAGES + AFTER_SUFFIX, moving_targets, *common, (CORONAL, SAGITTAL), True, False),
        ("dynamic", MOVING_IMAGES, moving_targets, *common, (CORONAL, SAGITTAL), False, False),
        ("dynamic", MOVING_IDEAL + AFTER_SUFFIX, moving_targets, *common, None, True, False),
        ("dynamic", MOVING_IDEAL, moving_targets, *common, None, False, False),
        ("dynamic", MOVING_IDEAL + DAMPED_SUFFIX, moving_targets, *damped, None, True, False),
        ("ideal", "ideal tip sensor (0.5 mm noise)", targets, *common),
        *(("images", name, targets, *common, *how) for name, *how in PLANS),
    ]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        done = {}
        for row in pool.map(_task, jobs):
            done[row.name] = row
            print(f"{row.name}: done ({time.perf_counter() - clock:.0f} s)", flush=True)
    rows = [done["ideal tip sensor (0.5 mm noise)"], *(done[name] for name, *_ in PLANS)]
    moving = [
        done[name + suffix] for suffix in ("", AFTER_SUFFIX, DAMPED_SUFFIX) for name in (MOVING_IDEAL, MOVING_IMAGES)
    ] + [done[MOVING_PIXELS + AFTER_SUFFIX], done[MOVING_PIXELS + DAMPED_SUFFIX]]
    lines = [
        f"## The loop on images: {len(targets)} targets (target seed {args.target_seed}), {args.frames} frames each, "
        f"5 Hz, latency 1 frame, quasi-static simulator (seed {args.seed})",
        "",
        "| tip from | within 1 mm in <= 10 frames | frames to 1 mm (median / max) "
        "| steady-state error median / max (mm) | final status | 'settled' while > 2 mm off | frames not tracked |",
        "|---|---:|---|---|---|---:|---:|",
    ]
    for row in rows:
        s = row.summary
        lines.append(f"| {row.name} | {100 * s.met:.0f} % | {_frames(s.settle_1mm)} "
                     f"| {1e3 * np.median(s.steady):.2f} / {1e3 * s.steady.max():.2f} | {_statuses(s.statuses)} "
                     f"| {s.silent} | {_untracked(row)} |")  # fmt: skip
    lines += ["", "The tracked tip against the truth, every tracked frame of the loop:", "",
              "| tip from | frames | in plane median / p95 (mm) | out of plane (y) median / p95 (mm) "
              "| 95 % region holds the truth: in / out of plane (target 90-98 %) | median sigma of y (mm) |",
              "|---|---:|---|---|---|---:|"]  # fmt: skip
    for row in [*rows[1:], moving[1], moving[3], moving[6]]:
        in_plane, out_of_plane = _tracking_errors(row)
        covered_in, covered_out, sigma_y = _coverage(row)
        name = f"{row.name} (next section)" if row.dynamic is not None else row.name
        lines.append(f"| {name} | {len(in_plane)} | {1e3 * np.median(in_plane):.2f} / "
                     f"{1e3 * np.percentile(in_plane, 95):.2f} | {1e3 * np.median(out_of_plane):.2f} / "
                     f"{1e3 * np.percentile(out_of_plane, 95):.2f} | {100 * covered_in:.0f} % / "
                     f"{100 * covered_out:.0f} % | {1e3 * sigma_y:.2f} |")  # fmt: skip
    lines += ["", "'settled' while > 2 mm off: the loop's final status is settled while the true steady-state "
              "error is above 2 mm (the measured tip, not the true one, is on the target); "
              f"'{SETTLED_IN_PLANE}' (counted there too): settled along the directions the tracker measures "
              "(use_covariance), its status saying that the direction out of the image plane is not "
              "judged."]  # fmt: skip
    lines += ["", *_moving_section(args, moving_targets, moving)]
    reasons = {row.name: row.untracked for row in [*rows, *moving] if row.untracked}
    if reasons:
        lines += ["", f"Frames not tracked, by reason: {reasons}"]
    load = os.getloadavg()
    lines += ["", f"Both sections in one run, the rows spread over {max(1, args.jobs)} processes; wall time "
              f"{time.perf_counter() - clock:.0f} s; load average {load[0]:.1f} "
              f"on {os.cpu_count()} cores (a shared machine)."]  # fmt: skip
    text = "\n".join(lines) + "\n"
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "closed_loop_images.md").write_text(text)
    print("\n" + text, flush=True)
    return text


def _untracked(row: Row) -> str:
    return "-" if row.untracked is None else str(sum(row.untracked.values()))


def _moving_section(args: argparse.Namespace, targets: Sequence[TargetStep], rows: Sequence[Row]) -> list[str]:
    """The table of the loop on the moving catheter."""
    lines = [
        f"## On the moving catheter: the first {len(targets)} targets, {args.frames} frames each, 5 Hz, "
        f"latency 1 frame (seed {args.seed}); the moving as-built catheter at N = {DYNAMIC_SEGMENTS}, "
        "each image rendered at its acquisition instant; today's controller, the dynamic bench's after "
        "controller (bench/closed_loop_dynamic.py's AFTER, on the nominal dynamic model), and that controller "
        f"damping the swing instead of shaping ({DAMPING})",
        "",
        "| tip from | within 1 mm in <= 10 frames (true tip at the images) | within 1 mm in <= 2 s (50 Hz true tip) "
        "| within 1 mm in <= 3 s (50 Hz true tip) | frames to 1 mm (median / max) | time to 1 mm, s (median / max) "
        "| swing late (last 2 s), mm (median / max) | steady-state error median / max (mm) | final status "
        "| 'settled' while > 2 mm off | frames not tracked |",
        "|---|---:|---:|---:|---|---|---|---|---|---:|---:|",
    ]
    for row in rows:
        s, d = row.summary, row.dynamic
        assert d is not None
        statuses = _statuses(s.statuses) + (f"; {d.void} void (a step of the moving catheter failed)" if d.void else "")
        lines.append(f"| {row.name} | {100 * s.met:.0f} % | {100 * row.within_2s:.0f} % | {100 * d.met:.0f} % "
                     f"| {_frames(s.settle_1mm)} "
                     f"| {_median_max(d.seconds)} | {_median_max(d.late, 1e3)} | {_steady(s.steady)} | {statuses} "
                     f"| {s.silent} | {_untracked(row)} |")  # fmt: skip
    lines += ["", "Within 1 mm: of the true tip at the image times (from that frame on every image of the dwell "
              "within, as in the quasi-static table), and of the true tip sampled at 50 Hz (from that time on "
              "every sample of the dwell within: the swing between images counts). Swing late: the true tip's "
              "largest distance from the as-built equilibrium of the delivered currents over the dwell's last "
              "2 s (bench/closed_loop_dynamic.py). A void target (a step of the moving catheter failed) is "
              "counted, not judged. A target with no tracked image has no steady-state error (the mean of "
              "its last 5 tracked images): counted beside the figure."]  # fmt: skip
    lines += ["", "Targets not within 1 mm of the true tip at the images in <= 10 frames:", "",
              "| tip from | target | position (mm) | frames to 1 mm | images tracked | final status |",
              "|---|---:|---|---|---:|---|"]  # fmt: skip
    for row in rows:
        for k, (target, frames, tracked, status) in enumerate(row.per_target):
            if status != "void" and (frames is None or frames > SETTLE_WITHIN):
                position = np.round(1e3 * target, 1).tolist()
                lines.append(f"| {row.name} | {k + 1} | {position} | {frames or 'never'} | {tracked} | {status} |")
    return lines


def _steady(steady: np.ndarray) -> str:
    """m -> 'median / max' mm over the targets that have one, and how many have none."""
    known = steady[np.isfinite(steady)]
    text = f"{1e3 * np.median(known):.2f} / {1e3 * known.max():.2f}" if len(known) else "none"
    missing = len(steady) - len(known)
    return text + (f", {missing} without a tracked image" if missing else "")
