"""Tracking on simulated MR images (issue 20): the tracked tip against the truth.

The truth is the as-built catheter (``msg_config/prototype_as_built.yaml``, N = 100, as
the scanner simulator has it) under random currents; its images are rendered by
:mod:`magcath_ros.imaging.render` (the coronal slice through the clamp, optionally the
sagittal one too; Rician noise at the setting's SNR); the tracker
(:class:`magcath_ros.imaging.tracker.Tracker`) tracks them with the nominal model
(``msg_config/prototype.yaml``, N = 27), knowing the delivered currents and the field.

**The shapes**: at each current level L (0, 50, 100, 200 mA), ``--shapes`` current
vectors: one axial coil (chosen at random) at +-L, the other axial coil uniform in
[-L, L], each side coil uniform in [-L/4, L/4] (the axial coils bend the catheter in the
coronal plane, the side coils twist it out of it); field (-3, 0, 0) T. The same shapes
for every setting of a level, each image with its own noise.

**The settings**: the default (2.19 mm pixels, 128 x 128, 5 mm thick, TE 5 ms, SNR 20,
one coronal slice, a fresh tracker for each image: the cold start); the same with the
tracker kept from image to image (the stream, as the node runs); two slices (coronal +
sagittal); pixels of 1.1 and 3.3 mm (the same 280 mm field of view: 256 and 85 pixels);
SNR 5, 10, 40. And **truths drawn from the tracker's prior**: the as-built catheter of
the other settings departs from the nominal in the image plane only (its rest force is
along x), so it cannot tell whether the intervals hold for a catheter that departs out of
it. In these rows each shape has a catheter of its own, the nominal with the departures of
the tracker's own :class:`~magcath_ros.imaging.shape_model.Prior` drawn at random: E times
exp(N(0, 0.2)), a rest tip force N(0, 0.5 mN) in x and in y, each coil set moved N(0, 3 mm)
along the tube, its torque and weight too (a set moved past the tip is drawn again). Over
truths drawn from the prior, a calibrated 95 % region holds the truth 95 % of the time.

**The figures**: the in-plane tip error (the error's part in the coronal plane, x-z) and
the out-of-plane one (|y|), median and 95th percentile; how often the 95 % region holds
the truth (in the plane: the 2-D ellipse of the x-z covariance, chi^2 with 2 degrees of
freedom; out of it: +-1.96 sigma of y); the images refused and why; the tracker's time
per image (its own wall clock, median and 95th percentile, and the CPU time; the
machine's load average and its speed, a warm solve's time, are in the output); the CPU time of
rendering one image.

Writes ``bench/results/tracking.md``, ``bench/results/tracking.json`` and
``bench/results/tracking.png`` (one image at each level, the true and tracked centrelines
over it). Usage::

    PYTHONPATH=. python bench/tracking.py [--shapes 50] [--seed 0] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from magcath_ros.imaging.render import render, scene_from_solution
from magcath_ros.imaging.shape_model import Prior
from magcath_ros.imaging.slices import CORONAL, SAGITTAL, Slice, centred_slice
from magcath_ros.imaging.tracker import Tracker, TrackerSettings
from magcath_ros.model import DeflectionModel, Solution, load_catheter
from magcath_ros.model.catheter import Catheter

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "tracking.md"
AS_BUILT = ROOT / "msg_config" / "prototype_as_built.yaml"
NOMINAL = ROOT / "msg_config" / "prototype.yaml"
TRUTH_SEGMENTS = 100
TRACKER_SEGMENTS = 27
FIELD = (-3.0, 0.0, 0.0)
LEVELS = (0.0, 0.05, 0.1, 0.2)  # A
CHI2_2_95 = 5.991  # chi^2 quantile, 2 degrees of freedom, 95 %
Z_95 = 1.959964
FOV = 128 * 2.19e-3  # m, the default field of view


@dataclass(frozen=True)
class Setting:
    name: str
    pixel: float = 2.19e-3
    snr: float = 20.0
    sagittal: bool = False
    stream: bool = False
    truths_from_prior: bool = False  # each shape's catheter drawn from the tracker's prior (module docstring)
    void_pattern: bool = False  # the tracker fits the voids' pixels too (TrackerSettings.void_pattern)

    def slices(self) -> list[Slice]:
        n = round(FOV / self.pixel)
        coronal = centred_slice(
            "coronal", CORONAL.row_direction, CORONAL.column_direction, shape=(n, n), pixel=self.pixel
        )
        planes = [coronal]
        if self.sagittal:
            planes.append(
                centred_slice(
                    "sagittal", SAGITTAL.row_direction, SAGITTAL.column_direction, shape=(n, n), pixel=self.pixel
                )
            )
        return planes

    @property
    def shape(self) -> tuple[int, int]:
        n = round(FOV / self.pixel)
        return (n, n)


SETTINGS = (
    Setting("default (cold start)"),
    Setting("default, stream", stream=True),
    Setting("two slices", sagittal=True),
    Setting("pixel 1.1 mm", pixel=1.1e-3),
    Setting("pixel 3.3 mm", pixel=3.3e-3),
    Setting("SNR 5", snr=5.0),
    Setting("SNR 10", snr=10.0),
    Setting("SNR 40", snr=40.0),
    Setting("one slice, truths from the prior", truths_from_prior=True),
    Setting("two slices, truths from the prior", sagittal=True, truths_from_prior=True),
    Setting("voids' pixels (cold start)", void_pattern=True),
    Setting("voids' pixels, stream", stream=True, void_pattern=True),
    Setting("one slice, truths from the prior, voids' pixels", truths_from_prior=True, void_pattern=True),
)


def shapes(truth: DeflectionModel, level: float, count: int, rng: np.random.Generator) -> list[Solution]:
    """``count`` as-built equilibria at current level ``level`` (see the module docstring)."""
    out = []
    while len(out) < count:
        c = np.zeros(6)
        axial = (0, 3)
        first = int(rng.integers(2))
        c[axial[first]] = level * rng.choice([-1.0, 1.0])
        c[axial[1 - first]] = rng.uniform(-level, level)
        c[[1, 2, 4, 5]] = rng.uniform(-level / 4.0, level / 4.0, size=4)
        sol = truth.solve(c, FIELD)
        if sol.converged and sol.stable:
            out.append(sol)
    return out


def drawn_truths(
    nominal: Catheter, level: float, count: int, rng: np.random.Generator
) -> list[tuple[DeflectionModel, Solution]]:
    """``count`` catheters drawn from the tracker's prior (module docstring), each at N = ``TRUTH_SEGMENTS``
    with one shape of ``shapes`` at ``level``."""
    prior = Prior()
    out = []
    while len(out) < count:
        tube = dataclasses.replace(
            nominal.tube, youngs_modulus=nominal.tube.youngs_modulus * math.exp(rng.normal(0.0, prior.log_stiffness))
        )
        force_x, force_y = rng.normal(0.0, prior.force, 2)
        sets = tuple(
            dataclasses.replace(s, position=s.position + rng.normal(0.0, prior.set_offset)) for s in nominal.coil_sets
        )
        try:
            catheter = dataclasses.replace(nominal, tube=tube, tip_force=(force_x, force_y, 0.0), coil_sets=sets)
            truth = DeflectionModel(catheter, TRUTH_SEGMENTS)
        except ValueError:  # a set moved past the tip: draw again
            continue
        out.append((truth, shapes(truth, level, 1, rng)[0]))
    return out


def scenes(
    seed: int, count: int
) -> tuple[DeflectionModel, DeflectionModel, dict[float, list[Solution]], dict[float, list[tuple]]]:
    """The as-built truth, the nominal model, ``count`` as-built shapes per level and ``count`` truths
    drawn from the prior per level (module docstring), all from ``seed``."""
    truth = DeflectionModel(load_catheter(AS_BUILT), TRUTH_SEGMENTS)
    nominal = DeflectionModel(load_catheter(NOMINAL), TRACKER_SEGMENTS)
    nominal.load_kernels()
    rng = np.random.default_rng([seed, 1])
    solutions = {level: shapes(truth, level, count, rng) for level in LEVELS}
    nominal_catheter = load_catheter(NOMINAL)
    drawn = {level: drawn_truths(nominal_catheter, level, count, rng) for level in LEVELS}
    return truth, nominal, solutions, drawn


def machine_reference(model: DeflectionModel, runs: int = 200) -> float:
    """The machine's speed, so that runs can be compared: the median wall time (s) of a warm solve of
    ``model`` (N = 27) 1 mA from its last solution, ``bench/before_after.py``'s "midpoint N=27 warm"."""
    currents = {"proximal_axial": 0.2, "distal_axial": 0.2}
    nudged = {"proximal_axial": 0.199, "distal_axial": 0.2}
    base = model.solve(currents, FIELD)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        model.solve(nudged, FIELD, initial=base)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def setting_seed(seed: int, index: int, level: float) -> int:
    """The noise seed of the setting ``SETTINGS[index]`` at ``level`` (A)."""
    return seed * 1000 + index * 10 + int(level * 100)


def track_setting(
    setting: Setting,
    truths: list[tuple[DeflectionModel, Solution]],
    nominal: DeflectionModel,
    seed: int,
    tracker_class: type[Tracker] = Tracker,
) -> list[dict]:
    """Each (truth, shape) of ``truths`` rendered and tracked in ``setting`` by a ``tracker_class``."""
    planes = setting.slices()
    rng = np.random.default_rng(seed)
    settings = TrackerSettings(void_pattern=setting.void_pattern)
    tracker = tracker_class(nominal, planes, settings)
    rows = []
    for truth, sol in truths:
        render_cpu = time.process_time()
        scene = scene_from_solution(truth, sol, snr=setting.snr)
        images = {p.frame_id: render(p, setting.shape, scene, rng) for p in planes}
        render_cpu = (time.process_time() - render_cpu) / len(planes)
        if not setting.stream:
            tracker = tracker_class(nominal, planes, settings)
        cpu = time.process_time()
        result = tracker.track(images, sol.currents, FIELD)
        cpu = time.process_time() - cpu
        row = {
            "ok": result.ok,
            "reason": result.reason,
            "time": result.fit_time,
            "cpu": cpu,
            "render_cpu": render_cpu,
            "true_y": float(sol.tip_position[1]),
        }
        if result.ok:
            error = result.tip - sol.tip_position
            cov = result.tip_covariance
            in_plane = error[[0, 2]]
            cov_in = cov[np.ix_([0, 2], [0, 2])]
            row |= {
                "in_plane": float(np.linalg.norm(in_plane)),
                "out_of_plane": float(abs(error[1])),
                "covered_in": bool(in_plane @ np.linalg.solve(cov_in, in_plane) <= CHI2_2_95),
                "covered_out": bool(abs(error[1]) <= Z_95 * math.sqrt(cov[1, 1])),
                "sigma_in": float(math.sqrt(np.trace(cov_in) / 2.0)),
                "sigma_out": float(math.sqrt(cov[1, 1])),
                "confidence": result.confidence,
            }
        rows.append(row)
    return rows


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["ok"]]
    reasons = Counter(r["reason"].split(":")[0] for r in rows if not r["ok"])
    times = np.array([r["time"] for r in rows])
    out = {"images": len(rows), "tracked": len(ok), "refused": dict(reasons)}
    out["time_median_ms"] = float(np.median(times) * 1e3)
    out["time_p95_ms"] = float(np.percentile(times, 95) * 1e3)
    out["cpu_median_ms"] = float(np.median([r["cpu"] for r in rows]) * 1e3)
    out["render_cpu_median_ms"] = float(np.median([r["render_cpu"] for r in rows]) * 1e3)
    if ok:
        e_in = np.array([r["in_plane"] for r in ok])
        e_out = np.array([r["out_of_plane"] for r in ok])
        out |= {
            "in_median_mm": float(np.median(e_in) * 1e3),
            "in_p95_mm": float(np.percentile(e_in, 95) * 1e3),
            "out_median_mm": float(np.median(e_out) * 1e3),
            "out_p95_mm": float(np.percentile(e_out, 95) * 1e3),
            "coverage_in": float(np.mean([r["covered_in"] for r in ok])),
            "coverage_out": float(np.mean([r["covered_out"] for r in ok])),
            "sigma_in_median_mm": float(np.median([r["sigma_in"] for r in ok]) * 1e3),
            "sigma_out_median_mm": float(np.median([r["sigma_out"] for r in ok]) * 1e3),
            "true_y_median_mm": float(np.median(np.abs([r["true_y"] for r in rows])) * 1e3),
        }
    return out


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def table(results: dict, names: list[str]) -> list[str]:
    lines = [
        "| setting | current (mA) | tracked | in-plane median / p95 (mm) | out-of-plane median / p95 (mm) "
        "| 95 % region holds the truth: in / out of plane | median sigma in / out (mm) | time median / p95 (ms) "
        "| CPU time median (ms) | rendering CPU time per image, median (ms) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in names:
        for level, s in results[name].items():
            lines.append(
                f"| {name} | {level} | {s['tracked']}/{s['images']} "
                f"| {_fmt(s.get('in_median_mm'))} / {_fmt(s.get('in_p95_mm'))} "
                f"| {_fmt(s.get('out_median_mm'))} / {_fmt(s.get('out_p95_mm'))} "
                f"| {_fmt(100 * s['coverage_in'], 0) if 'coverage_in' in s else '-'} % / "
                f"{_fmt(100 * s['coverage_out'], 0) if 'coverage_out' in s else '-'} % "
                f"| {_fmt(s.get('sigma_in_median_mm'))} / {_fmt(s.get('sigma_out_median_mm'))} "
                f"| {_fmt(s['time_median_ms'], 0)} / {_fmt(s['time_p95_ms'], 0)} | {_fmt(s['cpu_median_ms'], 0)} "
                f"| {_fmt(s['render_cpu_median_ms'], 0)} |"
            )
    return lines


def picture(truth: DeflectionModel, nominal: DeflectionModel, solutions: dict, path: Path, seed: int) -> None:
    """One default image per current level with the true and the tracked centreline and tip."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng([seed, 7])
    fig, axes = plt.subplots(1, len(LEVELS), figsize=(4.0 * len(LEVELS), 4.4))
    for ax, level in zip(axes, LEVELS, strict=True):
        sol = solutions[level][0]
        image = render(CORONAL, (128, 128), scene_from_solution(truth, sol), rng)
        result = Tracker(nominal, [CORONAL]).track({"coronal": image}, sol.currents, FIELD)
        extent = _extent(CORONAL, image.shape)
        ax.imshow(image, cmap="gray", vmin=0.0, vmax=1.2, extent=extent)
        ax.plot(sol.positions[:, 0] * 1e3, sol.positions[:, 2] * 1e3, "-", color="tab:green", lw=1, label="true")
        ax.plot(*(sol.tip_position[[0, 2]] * 1e3), "o", color="tab:green", ms=5, mfc="none")
        title = f"{round(level * 1000)} mA"
        if result.ok:
            ax.plot(result.path[:, 0] * 1e3, result.path[:, 2] * 1e3, "--", color="tab:red", lw=1, label="tracked")
            ax.plot(*(result.tip[[0, 2]] * 1e3), "x", color="tab:red", ms=6)
            error = np.linalg.norm((result.tip - sol.tip_position)[[0, 2]]) * 1e3
            title += f": in-plane tip error {error:.2f} mm"
        else:
            title += ": refused"
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("z (mm)")
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle("Simulated coronal images (2.19 mm, SNR 20) of the as-built catheter, tracked with the nominal model")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _extent(plane: Slice, shape: tuple[int, int]) -> tuple[float, float, float, float]:
    """imshow's extent (mm) of a coronal image: columns along x, rows along z."""
    first = plane.pixel_to_base(-0.5, -0.5) * 1e3
    last = plane.pixel_to_base(shape[0] - 0.5, shape[1] - 0.5) * 1e3
    return (first[0], last[0], last[2], first[2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shapes", type=int, default=50, help="shapes per current level (default 50)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="the default setting only")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    load_before = os.getloadavg()
    started = time.perf_counter()
    truth, nominal, solutions, drawn = scenes(args.seed, args.shapes)
    settings = SETTINGS[:1] if args.quick else SETTINGS
    rng = np.random.default_rng([args.seed, 2])
    # Warm the tracker's and the renderer's kernels before any clock runs.
    Tracker(nominal, [CORONAL]).track(
        {"coronal": render(CORONAL, (128, 128), scene_from_solution(truth, solutions[0.2][0]), rng)},
        solutions[0.2][0].currents,
        FIELD,
    )
    reference_before = machine_reference(nominal)
    results: dict[str, dict[int, dict]] = {}
    for k, setting in enumerate(settings):
        results[setting.name] = {}
        for level in LEVELS:
            truths = drawn[level] if setting.truths_from_prior else [(truth, sol) for sol in solutions[level]]
            rows = track_setting(setting, truths, nominal, seed=setting_seed(args.seed, k, level))
            results[setting.name][round(level * 1000)] = summarise(rows)
            print(setting.name, round(level * 1000), results[setting.name][round(level * 1000)], flush=True)
    load_after = os.getloadavg()
    reference_after = machine_reference(nominal)
    elapsed = time.perf_counter() - started
    default = results[SETTINGS[0].name]
    refused = Counter()
    for name in results:
        for s in results[name].values():
            refused.update(s["refused"])
    lines = [
        "# Tracking the tip on simulated MR images",
        "",
        f"`PYTHONPATH=. python bench/tracking.py --shapes {args.shapes} --seed {args.seed}"
        f"{' --quick' if args.quick else ''}`: the as-built catheter (N = {TRUTH_SEGMENTS}) rendered, "
        f"tracked with the nominal model (N = {TRACKER_SEGMENTS}); {args.shapes} shapes per current level "
        "(one axial coil at the level, the other axial uniform up to it, the side coils up to a quarter of it), "
        "each image with its own noise. In plane: the error's part in the coronal (x-z) plane; out of plane: |y|. "
        "The 95 % region: the x-z covariance's ellipse (chi^2, 2 degrees of freedom) and +-1.96 sigma of y.",
        "",
        "## Targets at 2.19 mm and SNR 20",
        "",
        "| current (mA) | in-plane median (mm, target <= 0.5) | in-plane p95 (mm, target <= 1.0) "
        "| in-plane coverage (target 90-98 %) | out-of-plane coverage (target 90-98 %) "
        "| time median (ms, target <= 20) | CPU time median (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for level, s in default.items():
        lines.append(
            f"| {level} | {_fmt(s.get('in_median_mm'))} | {_fmt(s.get('in_p95_mm'))} "
            f"| {_fmt(100 * s.get('coverage_in', math.nan), 0)} % | {_fmt(100 * s.get('coverage_out', math.nan), 0)} % "
            f"| {_fmt(s['time_median_ms'], 0)} | {_fmt(s['cpu_median_ms'], 0)} |"
        )
    lines += ["", "## Every setting", ""]
    lines += table(results, list(results))
    lines += [
        "",
        "## Refusals",
        "",
        "Images the tracker refused, over every setting, by reason: "
        + (", ".join(f"{reason} ({n})" for reason, n in refused.most_common()) if refused else "none")
        + ".",
        "",
        "## The machine",
        "",
        f"Times are the tracker's own wall clock per image (features, fit, covariance; the rendering not "
        f"counted) and the process's CPU time over the same call (and, apart, over rendering one image of the "
        f"truth: the simulator's cost per slice and frame), on a 2-core machine: load average "
        f"{load_before[0]:.1f} at the start, {load_after[0]:.1f} at the end; the whole run took {elapsed:.0f} s. "
        f"The machine's speed (a warm solve of the nominal model, `bench/before_after.py`'s \"midpoint N=27 "
        f'warm", median of 200): {reference_before * 1e3:.3f} ms at the start, {reference_after * 1e3:.3f} ms at '
        "the end. "
        + (
            "Under such load the wall clock overstates what the tracker costs on a machine of its own; the CPU "
            "time is closer to it."
            if max(load_before[0], load_after[0]) > 1.5
            else "The load was low; the warm solve's time says how fast the machine ran."
        ),
        "",
    ]
    picture(truth, nominal, solutions, args.output.with_suffix(".png"), args.seed)
    lines[4:4] = [f"![tracked images]({args.output.with_suffix('.png').name})", ""]
    args.output.write_text("\n".join(lines))
    args.output.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
