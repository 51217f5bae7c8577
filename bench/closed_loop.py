"""Closed-loop tip control against the as-built catheter, offline (simulated time, no ROS).

The controller (:class:`magcath_ros.control.FeedbackController`) runs on the nominal
model (``msg_config/prototype.yaml``, N = 27) and steers the simulated as-built catheter
(:class:`magcath_ros.control.ScannerSim`, N = 100) through a sequence of targets, each
held for ``--frames`` images; the same run with the controller's feedback off is the
open loop (the model's currents for the target, the same rate limit). Errors are the
*true* tip errors in each image (which only a simulation knows), against frames since
the target was set (frame 1 is the first image after it).

* **Workspace sweep** (default as-built catheter, 5 Hz, 0.5 mm noise): ``--targets``
  reachable targets across the workspace, the as-built catheter's own tips for currents
  of a scrambled Halton sample at 70 % of the limits (cold solves: the ramp-from-zero
  branch; ``--target-seed`` draws another set). Frames to settle within 1 mm and within
  2 sigma of the noise (settled: every later image of the dwell within), the steady-state
  error (mean of the last 5 images), commands with a current at its limit, and the
  controller's final status.
* **Robustness sweep** (``--robustness``): one departure at a time over E -30..+30 %,
  rest force 0-1 mN, the proximal set 0-5 mm off, noise 0.2-1 mm, 1-10 Hz, then the
  corners, then beyond the ranges until the loop stops converging; per setting the
  first ``--robust-targets`` targets. The controller keeps its defaults (it assumes
  0.5 mm of noise whatever the scanner's), except ``stale_after``, which a user sets
  above the latency: 2.5 frame periods.

* **The pull's weight** (``--reference-weights W,W,...``): the closed loop on the sweep's
  targets over ``--seeds`` noise seeds for each ``reference_weight``: the share of runs
  within 1 mm in at most 10 frames, and the runs never within 1 mm. Writes
  ``closed_loop_reference_weight.md``.
* **Other target sets** (``--target-seeds S,S,...``): for each, ``--targets`` targets drawn
  the same way with that Halton seed, ``--target-seed-noise`` noise seeds each, with the pull
  (the controller's ``reference_weight``, or ``--set``'s) and without it (0). Writes
  ``closed_loop_seeds.md``.

Writes ``closed_loop.md`` (the tables), ``closed_loop.json`` (every error) and
``closed_loop.png`` (error against frames) to ``--out-dir``; prints the tables.
``--dynamics`` runs the catheter that swings instead (:mod:`bench.closed_loop_dynamic`,
before and after; writes ``closed_loop_dynamic.md``).

* **On MR images** (``--images``): the sweep closed on the tracker's tip in rendered
  images beside the ideal sensor, on the quasi-static simulator and (the first
  ``--dynamic-targets``) on the moving catheter, the rows over ``--jobs`` processes; writes
  ``closed_loop_images.md`` only (:mod:`bench.closed_loop_images`).

    PYTHONPATH=. python bench/closed_loop.py [--targets 20] [--frames 30] [--seeds 10] [--robustness]
        [--images [--dynamic-targets 0] [--jobs 2]]
        [--reference-weights 0,0.005,0.0075,0.01,0.0125,0.015,0.02] [--target-seeds 12,13,14,15]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import qmc

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from magcath_ros.control import (  # noqa: E402
    FeedbackConfig,
    FeedbackController,
    ScannerConfig,
    ScannerSim,
    TargetStep,
)
from magcath_ros.control.feedback import SETTLED  # noqa: E402
from magcath_ros.control.loop import TargetRun, run_loop, settle_frame  # noqa: E402
from magcath_ros.model import Catheter, DeflectionModel, InverseSolver, load_catheter  # noqa: E402
from magcath_ros.model.catheter import catheter_to_dict  # noqa: E402

NOMINAL = ROOT / "msg_config" / "prototype.yaml"
AS_BUILT = ROOT / "msg_config" / "prototype_as_built.yaml"
FIELD = (-3.0, 0.0, 0.0)
MODEL_SEGMENTS, SIM_SEGMENTS = 27, 100
TARGET_SCALE = 0.7  # targets: tips of currents within 70 % of the limits
SETTLE_WITHIN = 10  # frames: the target is to settle within 1 mm in at most this many


@dataclass(frozen=True)
class Setting:
    """How the simulated catheter and scanner depart from the nominal model (SI units)."""

    name: str
    youngs_factor: float = 1.2
    rest_force: float = 3e-4  # N, along +x
    proximal_shift: float = 3e-3  # m, distal
    noise: float = 5e-4  # m per axis
    frame_rate: float = 5.0  # Hz
    drag_factor: float = 1.0  # the fluid's drag coefficients times this (--dynamics)
    added_mass: float = 1.0  # the fluid's added-mass coefficient (--dynamics)
    damping_factor: float = 1.0  # the tube's internal damping (retardation time) times this (--dynamics)

    def catheter(self, nominal: Catheter) -> Catheter:
        tube = dataclasses.replace(
            nominal.tube,
            youngs_modulus=nominal.tube.youngs_modulus * self.youngs_factor,
            retardation_time=nominal.tube.retardation_time * self.damping_factor,
        )
        sets = tuple(
            dataclasses.replace(s, position=s.position + self.proximal_shift) if s.name == "proximal" else s
            for s in nominal.coil_sets
        )
        fluid = nominal.fluid
        if (self.drag_factor, self.added_mass) != (1.0, 1.0):
            drag = ("normal_drag_coefficient", "viscous_drag_coefficient", "tangential_drag_coefficient")
            fluid = dataclasses.replace(fluid, added_mass_coefficient=self.added_mass,
                                        **{k: self.drag_factor * getattr(fluid, k) for k in drag})  # fmt: skip
        return dataclasses.replace(nominal, tube=tube, coil_sets=sets, tip_force=(self.rest_force, 0.0, 0.0),
                                   fluid=fluid)  # fmt: skip


DEFAULT = Setting("default as-built")


def robustness_settings() -> list[Setting]:
    one_at_a_time = (
        [Setting(f"E x {f:g}", youngs_factor=f) for f in (0.7, 0.85, 1.0, 1.15, 1.3)]
        + [Setting(f"rest force {1e3 * f:g} mN", rest_force=f) for f in (0.0, 2.5e-4, 5e-4, 7.5e-4, 1e-3)]
        + [Setting(f"proximal +{1e3 * d:g} mm", proximal_shift=d) for d in (0.0, 1.25e-3, 2.5e-3, 3.75e-3, 5e-3)]
        + [Setting(f"noise {1e3 * n:g} mm", noise=n) for n in (2e-4, 1e-3)]
        + [Setting(f"{r:g} Hz", frame_rate=r) for r in (1.0, 2.0, 10.0)]
    )
    corners = [
        Setting("corner: E x 0.7, 1 mN, +5 mm, 1 mm, 1 Hz", 0.7, 1e-3, 5e-3, 1e-3, 1.0),
        Setting("corner: E x 1.3, 1 mN, +5 mm, 1 mm, 1 Hz", 1.3, 1e-3, 5e-3, 1e-3, 1.0),
        Setting("corner: E x 0.7, 1 mN, +5 mm, 0.5 mm, 5 Hz", 0.7, 1e-3, 5e-3),
    ]
    beyond = (
        [Setting(f"beyond: E x {f:g}", youngs_factor=f) for f in (0.5, 2.0)]
        + [Setting(f"beyond: rest force {1e3 * f:g} mN", rest_force=f) for f in (2e-3, 4e-3)]
        + [Setting(f"beyond: proximal +{1e3 * d:g} mm", proximal_shift=d) for d in (1e-2, 2e-2)]
        + [Setting(f"beyond: noise {1e3 * n:g} mm", noise=n) for n in (2e-3, 4e-3)]
    )
    return one_at_a_time + corners + beyond


def workspace_targets(
    as_built: DeflectionModel, count: int, frames: int, frame_rate: float, seed: int = 11
) -> list[TargetStep]:
    """``count`` tips of the as-built catheter for Halton currents at 70 % of the limits that
    the nominal model reaches too (a cold inverse within its tolerance): targets the model
    cannot reach are the out-of-reach case, not a test of the loop. ``seed`` scrambles the sample."""
    nominal = InverseSolver(DeflectionModel(load_catheter(NOMINAL), MODEL_SEGMENTS))
    sample = qmc.Halton(d=len(as_built.coil_names), scramble=True, seed=seed).random(4 * count)
    targets = []
    for currents in (2.0 * sample - 1.0) * TARGET_SCALE * as_built.max_currents:
        solution = as_built.solve(currents, FIELD)
        if not (solution.converged and solution.stable):
            raise RuntimeError(f"the as-built catheter does not solve at {currents.tolist()} A: {solution.message}")
        nominal.reset()
        if nominal.solve(solution.tip_position, FIELD).status == "reached":
            targets.append(TargetStep(solution.tip_position.copy(), frames / frame_rate))
        if len(targets) == count:
            return targets
    raise RuntimeError(f"only {len(targets)} of {4 * count} sampled targets are reachable by the nominal model")


def run_setting(
    setting: Setting, targets: Sequence[TargetStep], feedback: bool, seed: int, overrides: dict[str, float]
) -> list[TargetRun]:
    catheter = setting.catheter(load_catheter(NOMINAL))
    sim = ScannerSim(
        DeflectionModel(catheter, SIM_SEGMENTS),
        ScannerConfig(field=FIELD, frame_rate=setting.frame_rate, tracking_noise=setting.noise, seed=seed),
    )
    config = FeedbackConfig(feedback=feedback, stale_after=2.5 / setting.frame_rate, **overrides)
    controller = FeedbackController(InverseSolver(DeflectionModel(load_catheter(NOMINAL), MODEL_SEGMENTS)), config)
    steps = [dataclasses.replace(t, dwell=t.dwell * DEFAULT.frame_rate / setting.frame_rate) for t in targets]
    return run_loop(sim, controller, steps)


@dataclass
class Summary:
    """The figures of one run of a target sequence."""

    settle_1mm: list[int | None]  # frames (1 = the first image after the target), None: not within the dwell
    settle_2sigma: list[int | None]
    steady: np.ndarray  # m
    limit_hits: int
    commands: int
    max_rate: float  # A/s
    statuses: Counter
    silent: int  # final status "settled" while the true error is above 2 mm
    errors: list[list[float]]  # m, per target, per frame

    @property
    def met(self) -> float:
        """Fraction of targets settled within 1 mm in at most SETTLE_WITHIN frames."""
        return float(np.mean([s is not None and s <= SETTLE_WITHIN for s in self.settle_1mm]))


def summarise(runs: Sequence[TargetRun], noise: float) -> Summary:
    def settle(errors: np.ndarray, threshold: float) -> int | None:
        """The frame (1-based) from which every image is within; ``None``: never, or no image at all."""
        k = settle_frame(errors, threshold) if len(errors) else None
        return None if k is None else k + 1

    steady = np.array([r.steady_error() for r in runs])
    return Summary(
        settle_1mm=[settle(r.true_errors, 1e-3) for r in runs],
        settle_2sigma=[settle(r.true_errors, 2.0 * noise) for r in runs],
        steady=steady,
        limit_hits=sum(r.limit_hits for r in runs),
        commands=sum(r.commands for r in runs),
        max_rate=max(r.max_rate for r in runs),
        statuses=Counter(r.final.status for r in runs if r.final is not None),
        silent=sum(
            int(r.final is not None and r.final.status == SETTLED and e > 2e-3)
            for r, e in zip(runs, steady, strict=True)
        ),
        errors=[np.round(r.true_errors, 7).tolist() for r in runs],  # m, to 0.1 um
    )


def _frames(values: Sequence[int | None]) -> str:
    settled = [v for v in values if v is not None]
    never = len(values) - len(settled)
    if not settled:
        return f"never ({never})"
    text = f"{np.median(settled):.0f} / {max(settled)}"
    return text + (f", {never} never" if never else "")


def _statuses(counts: Counter) -> str:
    return ", ".join(f"{name} {n}" for name, n in counts.most_common())


def workspace_table(open_loop: Summary, closed_loop: Summary, noise: float) -> str:
    lines = [
        "| loop | settled within 1 mm in <= 10 frames | frames to 1 mm (median / max) "
        f"| frames to 2 sigma = {2e3 * noise:g} mm (median / max) | steady-state error median / max (mm) "
        "| commands at a current limit | fastest current change (A/s) | final status |",
        "|---|---:|---|---|---|---:|---:|---|",
    ]
    for name, s in (("open loop", open_loop), ("closed loop", closed_loop)):
        lines.append(
            f"| {name} | {100 * s.met:.0f} % | {_frames(s.settle_1mm)} | {_frames(s.settle_2sigma)} "
            f"| {1e3 * np.median(s.steady):.2f} / {1e3 * s.steady.max():.2f} | {s.limit_hits} of {s.commands} "
            f"| {s.max_rate:.3f} | {_statuses(s.statuses)} |"
        )
    return "\n".join(lines)


def per_target_table(targets: Sequence[TargetStep], open_loop: Summary, closed_loop: Summary) -> str:
    lines = [
        "| target | position (mm) | open-loop steady error (mm) | closed loop: frames to 1 mm "
        "| closed-loop steady error (mm) | error in frames 1..10 (mm) |",
        "|---:|---|---:|---:|---:|---|",
    ]
    for k, target in enumerate(targets):
        errors = " ".join(f"{1e3 * e:.1f}" for e in closed_loop.errors[k][:10])
        frames = closed_loop.settle_1mm[k]
        lines.append(
            f"| {k + 1} | {np.round(1e3 * target.position, 1).tolist()} | {1e3 * open_loop.steady[k]:.2f} "
            f"| {'never' if frames is None else frames} | {1e3 * closed_loop.steady[k]:.2f} | {errors} |"
        )
    return "\n".join(lines)


def robustness_table(rows: Sequence[tuple[Setting, Summary, Summary]]) -> str:
    lines = [
        "| setting | open-loop steady error median / max (mm) | closed: within 1 mm in <= 10 frames "
        "| frames to 1 mm (median / max) | frames to 2 sigma (median / max) "
        "| closed-loop steady error median / max (mm) | current-limit commands | final status | silent failures |",
        "|---|---|---:|---|---|---|---:|---|---:|",
    ]
    for setting, open_loop, closed in rows:
        lines.append(
            f"| {setting.name} | {1e3 * np.median(open_loop.steady):.2f} / {1e3 * open_loop.steady.max():.2f} "
            f"| {100 * closed.met:.0f} % | {_frames(closed.settle_1mm)} | {_frames(closed.settle_2sigma)} "
            f"| {1e3 * np.median(closed.steady):.2f} / {1e3 * closed.steady.max():.2f} "
            f"| {closed.limit_hits} of {closed.commands} | {_statuses(closed.statuses)} | {closed.silent} |"
        )
    return "\n".join(lines)


def plot(open_loop: Summary, closed_loop: Summary, path: Path, frames: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=120)
    for name, s, colour in (("open loop", open_loop, "tab:red"), ("closed loop", closed_loop, "tab:blue")):
        e = 1e3 * np.array([row[:frames] + [row[-1]] * (frames - len(row)) for row in s.errors])
        x = np.arange(1, e.shape[1] + 1)
        for row in e:
            ax.plot(x, row, color=colour, lw=0.4, alpha=0.35)
        ax.plot(x, np.median(e, axis=0), color=colour, lw=2.0, label=f"{name}: median")
        ax.plot(x, np.percentile(e, 95, axis=0), color=colour, lw=1.2, ls="--", label=f"{name}: 95th percentile")
    ax.axhline(1.0, color="k", lw=0.8, ls=":", label="1 mm")
    ax.axvline(SETTLE_WITHIN, color="grey", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_ylim(0.05, 200)
    ax.set_xlabel("frames since the target was set (5 Hz)")
    ax.set_ylabel("true tip error (mm)")
    ax.set_title("20 targets, as-built catheter (E +20 %, 0.3 mN rest force, proximal set +3 mm)", fontsize=9)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


@dataclass(frozen=True)
class SeedRuns:
    """The closed loop on one target set over several noise seeds."""

    per_seed: list[int]  # targets within 1 mm in at most SETTLE_WITHIN frames, per seed
    never: int  # runs never within 1 mm
    runs: int

    @property
    def met(self) -> int:
        return sum(self.per_seed)

    @property
    def share(self) -> float:
        return self.met / self.runs


def over_seeds(
    targets: Sequence[TargetStep], seeds: Sequence[int], overrides: dict[str, float], known: dict[int, Summary]
) -> SeedRuns:
    """The closed loop over the noise ``seeds`` (``known``: summaries already run, by seed)."""
    per_seed, never, runs = [], 0, 0
    for seed in seeds:
        s = known.get(seed) or summarise(run_setting(DEFAULT, targets, True, seed, overrides), DEFAULT.noise)
        per_seed.append(sum(f is not None and f <= SETTLE_WITHIN for f in s.settle_1mm))
        never += sum(f is None for f in s.settle_1mm)
        runs += len(s.settle_1mm)
    return SeedRuns(per_seed, never, runs)


def reference_weight_table(weights: Sequence[float], rows: Sequence[SeedRuns], default: float) -> str:
    names = [f"{w:g}" + (" (default)" if w == default else " (no pull)" if w == 0.0 else "") for w in weights]
    return "\n".join([
        "| `reference_weight` | " + " | ".join(names) + " |",
        "|---|" + "---:|" * len(weights),
        "| within 1 mm in <= 10 frames | " + " | ".join(f"{100 * r.share:.1f} %" for r in rows) + " |",
        "| never within 1 mm | " + " | ".join(str(r.never) for r in rows) + " |",
    ])  # fmt: skip


def target_seeds_table(rows: Sequence[tuple[int, SeedRuns, SeedRuns]], weight: float) -> str:
    def cell(r: SeedRuns) -> str:
        return f"{100 * r.share:.1f} %" + (f" ({r.never} never within 1 mm)" if r.never else "")

    lines = [f"| targets | with the pull ({weight:g}) | without (0) |", "|---|---:|---:|"]
    lines += [f"| seed {seed} | {cell(pulled)} | {cell(unpulled)} |" for seed, pulled, unpulled in rows]
    total = [SeedRuns([sum(r[k].met for r in rows)], sum(r[k].never for r in rows), sum(r[k].runs for r in rows))
             for k in (1, 2)]  # fmt: skip
    lines.append(f"| all {total[0].runs} runs | {cell(total[0])} | {cell(total[1])} |")
    return "\n".join(lines)


def _numbers(text: str, kind: type) -> list:
    try:
        return [kind(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise SystemExit(f"expected a comma-separated list of {kind.__name__}s, got {text!r}") from exc


def _same(a: object, b: object) -> bool:
    """Equal structures, numbers to 1e-12 relative."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return bool(np.isclose(a, b, rtol=1e-12, atol=0.0))
    return a == b


def _overrides(items: Sequence[str]) -> dict[str, float]:
    fields = {f.name for f in dataclasses.fields(FeedbackConfig)}
    out = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in fields:
            raise SystemExit(f"--set: {name!r} is not a FeedbackConfig field ({', '.join(sorted(fields))})")
        out[name] = float(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--frames", type=int, default=30, help="images per target (the dwell)")
    parser.add_argument("--seed", type=int, default=0, help="the scanner's noise seed")
    parser.add_argument("--target-seed", type=int, default=11,
                        help="the seed of the targets' Halton sample (11: the README's sweep)")  # fmt: skip
    parser.add_argument("--seeds", type=int, default=1, help="also run the closed loop with this many noise seeds")
    parser.add_argument("--robustness", action="store_true", help="run the robustness sweep too")
    parser.add_argument("--robust-targets", type=int, default=10)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="override a FeedbackConfig field (tuning)")  # fmt: skip
    parser.add_argument(
        "--reference-weights",
        default="",
        metavar="W,W,...",
        help="sweep reference_weight over --seeds noise seeds (writes closed_loop_reference_weight.md)",
    )
    parser.add_argument("--target-seeds", default="", metavar="S,S,...",
                        help="other target sets, with and without the pull (writes closed_loop_seeds.md)")  # fmt: skip
    parser.add_argument("--target-seed-noise", type=int, default=5,
                        help="noise seeds per target set of --target-seeds (default 5)")  # fmt: skip
    parser.add_argument("--images", action="store_true",
                        help="instead: the closed loop on MR images (the tracker's tip) beside the ideal sensor "
                             "(bench/closed_loop_images.py; writes closed_loop_images.md)")  # fmt: skip
    parser.add_argument("--out-dir", type=Path, default=ROOT / "bench" / "results")
    parser.add_argument("--dynamics", action="store_true",
                        help="the moving catheter, before and after (bench/closed_loop_dynamic.py)")  # fmt: skip
    parser.add_argument("--dynamic-segments", type=int, default=SIM_SEGMENTS, help="N of the moving catheter")
    parser.add_argument("--jobs", type=int, default=1, help="--dynamics, --images: processes to spread the runs over")
    parser.add_argument("--dynamic-targets", type=int, default=0,
                        help="--images: the first this many targets on the moving catheter (0: all)")  # fmt: skip
    args = parser.parse_args()
    if args.dynamics:
        from bench.closed_loop_dynamic import main_dynamic

        main_dynamic(args)
        return
    overrides = _overrides(args.set)
    clock = time.perf_counter()
    as_built = DeflectionModel(load_catheter(AS_BUILT), SIM_SEGMENTS)
    if not _same(catheter_to_dict(as_built.catheter), catheter_to_dict(DEFAULT.catheter(load_catheter(NOMINAL)))):
        raise SystemExit(f"{AS_BUILT} is not the default setting {DEFAULT}")
    targets = workspace_targets(as_built, args.targets, args.frames, DEFAULT.frame_rate, args.target_seed)
    if args.images:
        from bench.closed_loop_images import images_report

        images_report(args, targets, overrides)
        return
    open_loop = summarise(run_setting(DEFAULT, targets, False, args.seed, overrides), DEFAULT.noise)
    closed_loop = summarise(run_setting(DEFAULT, targets, True, args.seed, overrides), DEFAULT.noise)
    report = [
        f"## Workspace sweep: {len(targets)} targets (target seed {args.target_seed}), {args.frames} frames "
        f"each, 5 Hz, 0.5 mm noise, latency 1 frame (seed {args.seed}{', ' + str(overrides) if overrides else ''})",
        "",
        workspace_table(open_loop, closed_loop, DEFAULT.noise),
        "",
        per_target_table(targets, open_loop, closed_loop),
    ]
    if args.seeds > 1:
        report += ["", f"### The same, {args.seeds} noise seeds x {args.targets} targets", "",
                   "| seeds | target runs | closed loop: settled within 1 mm in <= 10 frames | per seed "
                   f"(of {len(targets)}) | never within 1 mm |",
                   "|---|---:|---:|---|---:|"]  # fmt: skip
        s = over_seeds(targets, range(args.seeds), overrides, {args.seed: closed_loop})
        report.append(f"| 0..{args.seeds - 1} | {s.runs} | {s.met} ({100 * s.share:.1f} %) "
                      f"| {' '.join(map(str, s.per_seed))} | {s.never} |")  # fmt: skip
    print("\n".join(report), flush=True)
    raw = {"targets": [t.position.tolist() for t in targets], "open_loop": open_loop.errors,
           "closed_loop": closed_loop.errors}  # fmt: skip
    if args.robustness:
        rows = []
        for setting in robustness_settings():
            subset = targets[: args.robust_targets]
            rows.append((
                setting,
                summarise(run_setting(setting, subset, False, args.seed, overrides), setting.noise),
                summarise(run_setting(setting, subset, True, args.seed, overrides), setting.noise),
            ))  # fmt: skip
            print(f"{setting.name}: done ({time.perf_counter() - clock:.0f} s)", file=sys.stderr, flush=True)
        table = robustness_table(rows)
        report += ["", f"## Robustness sweep: the first {args.robust_targets} targets per setting", "", table]
        print("\n" + table)
        raw["robustness"] = {s.name: {"open_loop": o.errors, "closed_loop": c.errors} for s, o, c in rows}
    args.out_dir.mkdir(parents=True, exist_ok=True)
    weight = overrides.get("reference_weight", FeedbackConfig().reference_weight)
    if args.reference_weights:
        weights = _numbers(args.reference_weights, float)
        rows = [over_seeds(targets, range(args.seeds), {**overrides, "reference_weight": w}, {}) for w in weights]
        table = reference_weight_table(weights, rows, FeedbackConfig().reference_weight)
        tuning = f", {overrides}" if overrides else ""
        text = (f"## The pull's weight: {len(targets)} targets (target seed {args.target_seed}) x {args.seeds} noise "
                f"seeds, {args.frames} frames each{tuning}\n\n{table}\n")  # fmt: skip
        (args.out_dir / "closed_loop_reference_weight.md").write_text(text)
        print("\n" + text, flush=True)
    if args.target_seeds:
        noise_seeds = range(args.target_seed_noise)
        rows = []
        for target_seed in _numbers(args.target_seeds, int):
            others = workspace_targets(as_built, args.targets, args.frames, DEFAULT.frame_rate, target_seed)
            rows.append((target_seed, over_seeds(others, noise_seeds, {**overrides, "reference_weight": weight}, {}),
                         over_seeds(others, noise_seeds, {**overrides, "reference_weight": 0.0}, {})))  # fmt: skip
            print(f"target seed {target_seed}: done ({time.perf_counter() - clock:.0f} s)", file=sys.stderr, flush=True)
        text = (f"## Other target sets: {args.targets} targets each, {args.target_seed_noise} noise seeds each, "
                f"{args.frames} frames each; within 1 mm in <= 10 frames"
                f"{', ' + str(overrides) if overrides else ''}\n\n{target_seeds_table(rows, weight)}\n")  # fmt: skip
        (args.out_dir / "closed_loop_seeds.md").write_text(text)
        print("\n" + text, flush=True)
    (args.out_dir / "closed_loop.md").write_text("\n".join(report) + "\n")
    (args.out_dir / "closed_loop.json").write_text(json.dumps(raw))
    plot(open_loop, closed_loop, args.out_dir / "closed_loop.png", args.frames)
    written = ["closed_loop.{md,json,png}"] + ["closed_loop_reference_weight.md"] * bool(args.reference_weights)
    written += ["closed_loop_seeds.md"] * bool(args.target_seeds)
    print(f"\nwall time {time.perf_counter() - clock:.0f} s; wrote {', '.join(written)} to {args.out_dir}")


if __name__ == "__main__":
    main()
