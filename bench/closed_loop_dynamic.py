"""The closed loop on a catheter that swings (issue 19, section 4): before and after, in one run.

``bench/closed_loop.py --dynamics`` runs this. The simulated as-built catheter moves
(``ScannerConfig(dynamics=True)``: integrated in water between images in steps of 10 ms
under the currents the amplifiers deliver, each image at its acquisition instant); the
controller is the nominal model at N = 27 as in the quasi-static sweep. A target during
which a step of the moving catheter failed (the simulator then restarts it at rest) is
void: counted, not judged. In the same run, on the same targets and noise:

* **before**: today's controller, unchanged (``FeedbackConfig`` defaults, the quasi-static
  sweep's settings);
* **after**: the same controller with its corrections shaped at the destination's modes of
  the nominal dynamic model (``shaping``), the images compared with the model's moving
  tip (``observe_motion``) and "settled" said only once the swing that model predicts is
  within 0.3 mm (``settle_swing``: by itself the status only, the commands are the same without it),
  and its catheter refitted (E and a rest tip force) to the tips measured at each settled
  target (``calibrate_online``): :data:`AFTER`, the same with ZV shapers, and the same with the
  swing damped through the currents by the model's modal velocities instead of shaped
  (``damp_modes``, :mod:`magcath_ros.control.active_damping`): :data:`DAMPED` (:data:`CONTROLLERS`).

* **after, no corrections** (the sweep only): the after controller open loop on the nominal
  model (``feedback: False``, no calibration): the moves, no correction at all, to tell the swing the move
  leaves from the swing the corrections add.

Per target: frames to 1 mm (true tip at the images, as the quasi-static table), the time
to 1 mm of the true tip sampled at 50 Hz (from then on every sample of the dwell within),
and the **residual swing**: the largest distance, after that time, of the true tip (50 Hz)
from the as-built catheter's equilibrium for the currents delivered at that instant (the
part of the error that is motion, not the loop's aim). It is neither the amplitude about
the tip's mean (that would count the loop's own slow approach to the target as swing) nor
a peak-to-peak; the same definition for every controller. **Swing once settled** is the
same distance from the delivery of the image after which the loop's status stays
``settled`` (the controller's own judgement) to the dwell's end, and **said settled after**
the time of that image; none if it does not end settled. **Swing late** is the same distance
over the dwell's last 2 s, whether or not the tip came within 1 mm: what is left of the
motion 4 s after the target was set.
Targets: within 1 mm in at most 3 s (15 frames), swing below 0.3 mm. The robustness sweep
changes the simulated catheter's fluid (drag coefficients x 0.5 and x 1.5, added-mass
coefficient 0.5 and 1.5), the tube's internal damping (its retardation time x 0.5 and x 2: an assumption, not a
measurement) and a few of the quasi-static sweep's departures; the controller keeps its
nominal fluid and damping.

With ``--target-seeds S,S,...`` the controllers of :data:`CONTROLLERS` also run on other
target sets of ``--targets`` targets each (the Halton sample with those seeds), and the table
pools them with the sweep's: one set of targets is one sample of a controller's share.

Writes ``closed_loop_dynamic.md`` and ``closed_loop_dynamic.json`` to ``--out-dir``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.closed_loop import (
    AS_BUILT,
    DEFAULT,
    FIELD,
    MODEL_SEGMENTS,
    NOMINAL,
    SIM_SEGMENTS,
    Setting,
    workspace_targets,
)
from magcath_ros.control import FeedbackConfig, FeedbackController, ScannerConfig, ScannerSim, TargetStep
from magcath_ros.control.feedback import SETTLED
from magcath_ros.control.loop import TargetRun, run_loop, settle_frame
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
from magcath_ros.model.dynamics import CatheterDynamics
from magcath_ros.presets import SWINGING_CATHETER

SAMPLE_PERIOD = 0.02  # s: the true tip at 50 Hz
WITHIN = 1e-3  # m
WITHIN_S = 3.0  # s: the target's time to 1 mm
WITHIN_FRAMES = 15
SWING_LIMIT = 3e-4  # m

#: The after controller's settings: the package's settings for a catheter that swings
#: (:data:`magcath_ros.presets.SWINGING_CATHETER`, on top of the quasi-static sweep's): the
#: corrections shaped (ZVD) at the destination's modes, not the ramp to a new target (the quadratic drag
#: damps that large motion, where a shaper designed on the linearisation cancels little and costs its
#: duration), the images compared with the model's moving tip, settled said once that model's swing is
#: within the swing target, and the model recalibrated (E, a rest tip force) on the tips measured at each
#: settled target.
AFTER = dict(SWINGING_CATHETER)

#: The after controller with the swing damped through the currents instead of the shaping
#: (:mod:`magcath_ros.control.active_damping`), not (yet) the package's settings, and a model error believed
#: to drift less (0.03 mm a frame, not 0.1): each correction that the noise drives is an unshaped step that
#: stirs the swing, and with the default drift 26 of the 60 targets ended "settling" (this bench at bb3d187).
DAMPING = {"shaping": "none", "damp_modes": 2, "model_error_drift": 3e-5}  # on top of AFTER
DAMPED = {**AFTER, **DAMPING}

#: The controllers compared: today's, the after with each shaper (ZV: half the delay, less robust), and
#: the after one damping the swing instead.
CONTROLLERS = {"before": {}, "after, ZVD": AFTER, "after, ZV": {**AFTER, "shaping": "zv"}, "after, damped": DAMPED}

#: The sweep's controllers: also the after one without corrections (the swing that the moves leave).
SWEEP_CONTROLLERS = {**CONTROLLERS, "after, no corrections": {**AFTER, "feedback": False, "calibrate_online": False}}

LATE = 2.0  # s: the dwell's last seconds over which "swing late" is taken


def dynamic_settings() -> list[Setting]:
    """The fluid's departures (the simulated catheter's only), then some of the quasi-static sweep's."""
    return [
        Setting("drag x 0.5", drag_factor=0.5),
        Setting("drag x 1.5", drag_factor=1.5),
        Setting("added mass 0.5", added_mass=0.5),
        Setting("added mass 1.5", added_mass=1.5),
        Setting("tube damping x 0.5", damping_factor=0.5),
        Setting("tube damping x 2", damping_factor=2.0),
        Setting("E x 0.7", youngs_factor=0.7),
        Setting("E x 1.3", youngs_factor=1.3),
    ]


@dataclass
class DynamicRun:
    """One target on the moving catheter: the loop's record and the true tip at 50 Hz."""

    run: TargetRun
    void: str  # why the moving catheter's motion was lost during this target ("": it was not)
    times: np.ndarray  # s since the target was set
    tips: np.ndarray  # (K, 3) m
    equilibria: np.ndarray  # (K, 3) m: the as-built equilibrium tip for the currents delivered then

    @property
    def frames_to_1mm(self) -> int | None:
        errors = self.run.true_errors
        k = settle_frame(errors, WITHIN) if len(errors) else None  # no image delivered: never
        return None if k is None else k + 1

    @property
    def time_to_1mm(self) -> float | None:
        """s from the target to the first 50 Hz sample from which all are within 1 mm; ``None``: never."""
        errors = np.linalg.norm(self.tips - self.run.target.position, axis=1)
        outside = np.flatnonzero(errors > WITHIN)
        if len(outside) == 0:
            return 0.0
        last = int(outside[-1]) + 1
        return None if last >= len(errors) else float(self.times[last])

    @property
    def swing(self) -> float | None:
        """m: the largest distance of the true tip from the equilibrium after the time to 1 mm."""
        return self._swing_from(self.time_to_1mm)

    def _swing_from(self, start: float | None) -> float | None:
        """m: the largest distance of the true tip from the equilibrium from ``start`` (s since
        the target) to the dwell's end; ``None`` for no start or no sample after it."""
        after = self.times >= start if start is not None else np.zeros(len(self.times), dtype=bool)
        if not np.any(after):
            return None
        return float(np.max(np.linalg.norm(self.tips[after] - self.equilibria[after], axis=1)))

    @property
    def settled_from(self) -> float | None:
        """s from the target to the delivery of the image from which the loop's status stays
        ``settled`` to the dwell's end; ``None``: it does not end settled."""
        # (the dwell's last image is delivered after it, under the next target's status)
        end = self.run.start + self.run.target.dwell
        delivered = [record for record in self.run.frames if record.verdict and record.frame.delivery_time < end]
        if not delivered or delivered[-1].status != SETTLED:
            return None
        k = len(delivered) - 1
        while k > 0 and delivered[k - 1].status == SETTLED:
            k -= 1
        return float(delivered[k].frame.delivery_time - self.run.start)

    @property
    def settled_swing(self) -> float | None:
        """m: the largest distance of the true tip from the equilibrium once the loop says settled
        (from :attr:`settled_from` on); ``None``: it never says so for good."""
        return self._swing_from(self.settled_from)

    @property
    def late_swing(self) -> float:
        """m: the largest distance of the true tip from the equilibrium over the dwell's last ``LATE`` s."""
        return float(self._swing_from(self.run.target.dwell - LATE))


def run_dynamic(
    setting: Setting, targets: Sequence[TargetStep], controller_name: str, seed: int, segments: int
) -> list[DynamicRun]:
    """The loop (the controller of :data:`CONTROLLERS` named) on the moving as-built catheter of ``setting``."""
    catheter = setting.catheter(load_catheter(NOMINAL))
    as_built = DeflectionModel(catheter, segments)
    sim = ScannerSim(as_built, ScannerConfig(field=FIELD, frame_rate=setting.frame_rate, tracking_noise=setting.noise,
                                             seed=seed, dynamics=True, true_tip_rate=1.0 / SAMPLE_PERIOD))  # fmt: skip
    nominal = DeflectionModel(load_catheter(NOMINAL), MODEL_SEGMENTS)
    settings = SWEEP_CONTROLLERS[controller_name]
    config = FeedbackConfig(stale_after=2.5 / setting.frame_rate, **settings)
    controller = FeedbackController(InverseSolver(nominal), config, CatheterDynamics(nominal) if settings else None)
    samples: list[tuple[float, np.ndarray, np.ndarray]] = []
    failures: list[float] = []  # s: when a step of the moving catheter failed

    def observe(t: float) -> None:
        samples.extend((ts, tip, sim.applied_currents(ts)) for ts, tip in sim.true_tips())
        failures.extend([t] * (sim.moving.failed_steps - len(failures)))

    steps = [dataclasses.replace(t, dwell=t.dwell * DEFAULT.frame_rate / setting.frame_rate) for t in targets]
    return dynamic_runs(as_built, run_loop(sim, controller, steps, observe=observe), samples, failures)


def dynamic_runs(
    as_built: DeflectionModel,
    runs: Sequence[TargetRun],
    samples: Sequence[tuple[float, np.ndarray, np.ndarray]],
    failures: Sequence[float],
) -> list[DynamicRun]:
    """Each target's record on the moving ``as_built`` catheter: the loop's ``runs``, the true tip
    ``samples`` (s, tip m, delivered currents A) and the times (s) a step of the motion failed."""
    times = np.array([s[0] for s in samples])
    out = []
    solution = None
    for run in runs:
        chosen = [k for k, t in enumerate(times) if run.start <= t < run.start + run.target.dwell]
        tips = np.array([samples[k][1] for k in chosen]).reshape(-1, 3)
        equilibria = []
        for k in chosen:
            solution = as_built.solve(samples[k][2], FIELD, initial=solution)
            equilibria.append(solution.tip_position if solution.converged else np.full(3, np.nan))
        lost = [t for t in failures if run.start <= t < run.start + run.target.dwell]
        void = f"a step of the moving catheter failed at {lost[0]:.2f} s" if lost else ""
        out.append(DynamicRun(run, void, times[chosen] - run.start, tips,
                              np.array(equilibria).reshape(-1, 3)))  # fmt: skip
    return out


@dataclass
class DynamicSummary:
    frames: list[int | None]
    seconds: list[float | None]
    swings: list[float | None]  # m
    settled_times: list[float | None]  # s: from the target until the loop says settled for good
    settled_swings: list[float | None]  # m: the swing once the loop says settled
    late: list[float]  # m: the swing over the dwell's last LATE s
    steady: np.ndarray  # m
    statuses: dict[str, int]
    silent: int  # "settled" at the end while the true error is above 2 mm
    diverged: int  # never within 1 mm and not said so (the final status "settled")
    void: int  # targets during which the moving catheter's motion was lost (not judged)

    @property
    def met(self) -> float:
        """Share of targets within 1 mm of the true tip (50 Hz) in at most 3 s."""
        return float(np.mean([s is not None and s <= WITHIN_S for s in self.seconds]))

    @property
    def swing_met(self) -> float:
        return float(np.mean([s is not None and s < SWING_LIMIT for s in self.swings]))

    @property
    def settled_swing_met(self) -> float:
        return float(np.mean([s is not None and s < SWING_LIMIT for s in self.settled_swings]))


def summarise_dynamic(every: Sequence[DynamicRun]) -> DynamicSummary:
    """The figures over the runs that are not void (a void one is counted, not judged)."""
    runs = [r for r in every if not r.void]
    steady = np.array([r.run.steady_error() for r in runs])
    statuses: dict[str, int] = {}
    for r in runs:
        statuses[r.run.final.status] = statuses.get(r.run.final.status, 0) + 1
    return DynamicSummary(
        frames=[r.frames_to_1mm for r in runs],
        seconds=[r.time_to_1mm for r in runs],
        swings=[r.swing for r in runs],
        settled_times=[r.settled_from for r in runs],
        settled_swings=[r.settled_swing for r in runs],
        late=[r.late_swing for r in runs],
        steady=steady,
        statuses=statuses,
        silent=sum(int(r.run.final.status == SETTLED and e > 2e-3) for r, e in zip(runs, steady, strict=True)),
        diverged=sum(int(r.time_to_1mm is None and r.run.final.status == SETTLED) for r in runs),
        void=len(every) - len(runs),
    )


def _median_max(values: Sequence[float | None], scale: float = 1.0, digits: int = 2) -> str:
    known = [scale * v for v in values if v is not None]
    never = len(values) - len(known)
    if not known:
        return f"never ({never})"
    text = f"{np.median(known):.{digits}f} / {max(known):.{digits}f}"
    return text + (f", {never} never" if never else "")


HEADER = (
    "| controller | within 1 mm in <= 3 s (50 Hz true tip) | time to 1 mm, s (median / max) "
    "| frames to 1 mm (median / max) | residual swing after it, mm (median / max) | swing < 0.3 mm "
    "| said settled after, s (median / max) | swing once settled, mm (median / max) | once settled < 0.3 mm "
    "| swing late (last 2 s), mm (median / max) | steady-state error, mm (median / max) | final status "
    "| silent failures |"
)
RULE = "|---|---:|---|---|---|---:|---|---|---:|---|---|---|---:|"


def row(name: str, s: DynamicSummary) -> str:
    statuses = ", ".join(f"{k} {n}" for k, n in sorted(s.statuses.items(), key=lambda kv: -kv[1]))
    if s.void:
        statuses += f"; {s.void} void (a step of the moving catheter failed)"
    return (
        f"| {name} | {100 * s.met:.0f} % | {_median_max(s.seconds)} | {_median_max(s.frames, digits=0)} "
        f"| {_median_max(s.swings, 1e3)} | {100 * s.swing_met:.0f} % "
        f"| {_median_max(s.settled_times)} | {_median_max(s.settled_swings, 1e3)} | {100 * s.settled_swing_met:.0f} % "
        f"| {_median_max(s.late, 1e3)} "
        f"| {1e3 * np.median(s.steady):.2f} / {1e3 * s.steady.max():.2f} | {statuses} | {s.silent + s.diverged} |"
    )


def per_target(
    targets: Sequence[TargetStep],
    before: Sequence[DynamicRun],
    after: Sequence[DynamicRun],
    uncorrected: Sequence[DynamicRun],
) -> str:
    lines = [
        "| target | position (mm) | before: time to 1 mm (s) | before: swing (mm) | after, ZVD: time to 1 mm (s) "
        "| after, ZVD: swing (mm) | after, ZVD: swing late (mm) | after, no corrections: swing late (mm) "
        "| after, ZVD: error in frames 1..15 (mm) |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---|",
    ]

    def cell(v: float | None, scale: float = 1.0) -> str:
        return "never" if v is None else f"{scale * v:.2f}"

    for k, target in enumerate(targets):
        if before[k].void or after[k].void:
            why = before[k].void or after[k].void
            lines.append(f"| {k + 1} | {np.round(1e3 * target.position, 1).tolist()} | void: {why} | | | | | | |")
            continue
        open_loop = "void" if uncorrected[k].void else cell(uncorrected[k].late_swing, 1e3)
        errors = " ".join(f"{1e3 * e:.1f}" for e in after[k].run.true_errors[:15])
        lines.append(
            f"| {k + 1} | {np.round(1e3 * target.position, 1).tolist()} | {cell(before[k].time_to_1mm)} "
            f"| {cell(before[k].swing, 1e3)} | {cell(after[k].time_to_1mm)} | {cell(after[k].swing, 1e3)} "
            f"| {cell(after[k].late_swing, 1e3)} | {open_loop} | {errors} |"
        )
    return "\n".join(lines)


def _task(setting: Setting, targets: Sequence[TargetStep], name: str, seed: int, segments: int) -> list | str:
    """One run in a worker process: its records, or why it is void."""
    try:
        return run_dynamic(setting, targets, name, seed, segments)
    except RuntimeError as exc:
        return f"void: {exc}"


def _row(name: str, result: list | str) -> str:
    return f"| {name} | {result} |" if isinstance(result, str) else row(name, summarise_dynamic(result))


def other_target_sets(
    args, other_sets: dict[int, Sequence[TargetStep]], main: Sequence[list | str], others: Sequence[list | str]
) -> list[str]:
    """The table of ``--target-seeds``: each controller on other target sets of the same size, and pooled
    with the sweep's (a controller's share on one set of targets is one sample of it)."""
    names = list(CONTROLLERS)
    lines = [
        "",
        f"## Other target sets: {args.targets} targets each, the controllers of the sweep (target seeds "
        f"{', '.join(str(s) for s in other_sets)}; the sweep's is {args.target_seed})",
        "",
        HEADER.replace("| controller |", "| target seed | controller |"),
        RULE.replace("|---|", "|---|---|", 1),
    ]
    pooled = {name: list(run) for name, run in zip(names, main[: len(names)], strict=True) if not isinstance(run, str)}
    for k, seed in enumerate(other_sets):
        for j, name in enumerate(names):
            result = others[k * len(names) + j]
            lines.append(_row(name, result).replace("| ", f"| {seed} | ", 1))
            if isinstance(result, str):
                pooled.pop(name, None)
            elif name in pooled:
                pooled[name] += result
    for name in names:
        if name in pooled:
            lines.append(_row(name, pooled[name]).replace("| ", f"| all {1 + len(other_sets)} sets | ", 1))
    return lines


def main_dynamic(args) -> None:
    """``bench/closed_loop.py --dynamics``: the sweep (and ``--robustness``) before and after, the runs
    spread over ``--jobs`` processes (before and after interleaved)."""
    clock = time.perf_counter()
    as_built = DeflectionModel(load_catheter(AS_BUILT), SIM_SEGMENTS)
    targets = workspace_targets(as_built, args.targets, args.frames, DEFAULT.frame_rate, args.target_seed)
    segments = args.dynamic_segments
    subset = targets[: args.robust_targets]
    jobs = [(DEFAULT, targets, name) for name in SWEEP_CONTROLLERS]
    if args.robustness:
        jobs += [(setting, subset, name) for setting in dynamic_settings() for name in CONTROLLERS]
    seeds = [int(s) for s in args.target_seeds.split(",") if s.strip()]
    other_sets = {
        seed: workspace_targets(as_built, args.targets, args.frames, DEFAULT.frame_rate, seed) for seed in seeds
    }
    robust_count = len(jobs) - len(SWEEP_CONTROLLERS)
    jobs += [(DEFAULT, chosen, name) for chosen in other_sets.values() for name in CONTROLLERS]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(_task, setting, chosen, flag, args.seed, segments) for setting, chosen, flag in jobs]
        results = []
        for (setting, _, name), future in zip(jobs, futures, strict=True):
            results.append(future.result())
            print(f"{setting.name}, {name}: done ({time.perf_counter() - clock:.0f} s)", flush=True)
    count = len(SWEEP_CONTROLLERS)
    before, after, uncorrected = results[0], results[1], results[count - 1]
    load = os.getloadavg()
    report = [
        f"## A catheter that swings: {len(targets)} targets (target seed {args.target_seed}), {args.frames} frames "
        f"each, 5 Hz, 0.5 mm noise, latency 1 frame (seed {args.seed}); the moving as-built catheter at "
        f"N = {segments}, the controller at N = {MODEL_SEGMENTS}",
        "",
        f"Before: today's controller unchanged; after: {AFTER}, with ZVD or ZV shapers; after, damped: the same "
        f"with {DAMPING}; after, no corrections: "
        "the after controller open loop, on the nominal model. The moving catheter's failed steps are taken "
        "again in halves (down to 1/16 of the step); a target during which one still failed is void. One run "
        "on the same targets and noise, the runs "
        f"spread over {args.jobs} processes; the machine was shared (load average {load[0]:.1f} on "
        f"{os.cpu_count()} cores at the end, wall time {time.perf_counter() - clock:.0f} s).",
        "",
        HEADER,
        RULE,
        *[_row(name, result) for name, result in zip(SWEEP_CONTROLLERS, results[:count], strict=True)],
    ]
    if not any(isinstance(r, str) for r in (before, after, uncorrected)):
        report += ["", per_target(targets, before, after, uncorrected)]
    raw: dict = {"targets": [t.position.tolist() for t in targets], "after": AFTER}
    for name, runs in zip(SWEEP_CONTROLLERS, results[:count], strict=True):
        raw[name] = runs if isinstance(runs, str) else [
            {"times": np.round(r.times, 4).tolist(), "tips": np.round(r.tips, 7).tolist(),
             "image_errors": np.round(r.run.true_errors, 7).tolist()} for r in runs]  # fmt: skip
    if args.robustness:
        report += ["", f"## Robustness on the moving catheter: the first {args.robust_targets} targets per setting",
                   "", HEADER.replace("| controller |", "| setting | controller |"),
                   RULE.replace("|---|", "|---|---|", 1)]  # fmt: skip
        robust = slice(count, count + robust_count)
        for (setting, _, name), result in zip(jobs[robust], results[robust], strict=True):
            report.append(_row(name, result).replace("| ", f"| {setting.name} | ", 1))
    if other_sets:
        report += other_target_sets(args, other_sets, results[:count], results[count + robust_count :])
    print("\n".join(report), flush=True)
    out: Path = args.out_dir
    out.mkdir(parents=True, exist_ok=True)
    (out / "closed_loop_dynamic.md").write_text("\n".join(report) + "\n")
    (out / "closed_loop_dynamic.json").write_text(json.dumps(raw))
    print(f"\nwall time {time.perf_counter() - clock:.0f} s; wrote closed_loop_dynamic.{{md,json}} to {out}")
