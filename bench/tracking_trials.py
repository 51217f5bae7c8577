"""Changes to the tracker tried, on the shapes of ``bench/tracking.py`` (issue 20).

Both aim at the one-slice 95 % regions, which hold the truth 100 % of the time on the
as-built catheter (wider than the issue's 90-98 %) and less than 90 % on truths drawn from
the tracker's prior (``tracking.md``, the rows "truths from the prior"):

* **The reduced chi-square both ways** (:class:`ScaledBothWays`): the covariance scales the
  data's part by the residuals' reduced chi-square only where it exceeds 1
  (:meth:`~magcath_ros.imaging.uncertainty.TipUncertainty.noise_scale`). The residuals of the as-built
  catheter's images are about half the assumed feature noises, so the regions are wider than
  the scatter; this trial scales by it below 1 as well.
* **The tube's absence as a residual** (:class:`AbsenceResidual`): one slice shows no sign
  of a rest force across the plane, and the fit leaves it near the prior's zero
  (``docs/imaging.md``, "Truths from the prior"). Here each centreline node that the fit
  puts inside the slab (within half its thickness plus the tube's radius), in the image's
  field of view and clear of an energised coil set's void, but with fewer than
  ``slab_pixels`` tube pixels within ``tube_reach`` of its projection, adds the residual
  ``(half - |offset|) / ABSENCE_SIGMA``: the image says the tube is not there. The nodes
  are classified at each round's start and held for its Jacobian, as the tube pixels are;
  the forward difference breaks the sign's symmetry towards +y (only |y| is seen).

Three trials of the voids' pixels (``TrackerSettings.void_pattern``, an option of the tracker;
module docstring of :mod:`magcath_ros.imaging.tracker`, step 5): as they are; with their own
covariance across the plane (:class:`PixelsOwnAcross`), which the tracker holds to be no
narrower than the features' fit's; and at the image's noise (:class:`PixelsAtImageNoise`,
``pixel_noise_scale`` 1, not 2).

Each trial runs the default setting (one coronal slice, cold starts) and the one-slice
truths drawn from the prior, at every level, on exactly the images of ``tracking.py``'s
rows (the same seeds); the tracker as it is runs beside them, and the output says whether
its rows equal ``tracking.json``'s.

Writes ``bench/results/tracking_trials.md``. Usage::

    PYTHONPATH=. python bench/tracking_trials.py [--shapes 50] [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from bench.tracking import LEVELS, SETTINGS, _fmt, scenes, setting_seed, summarise, track_setting
from magcath_ros.imaging.slice_data import project
from magcath_ros.imaging.tracker import Tracker, TrackerSettings
from magcath_ros.imaging.uncertainty import TipUncertainty

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "tracking_trials.md"
TRACKING_JSON = ROOT / "bench" / "results" / "tracking.json"
ABSENCE_SIGMA = 1e-3  # m: how far inside the slab a node the image shows no tube at costs one sigma
ROWS = ("default (cold start)", "one slice, truths from the prior")  # SETTINGS' names


class ScaledBothWaysUncertainty(TipUncertainty):
    def noise_scale(self, data_residuals: np.ndarray, parameters: int) -> float:
        return float(data_residuals @ data_residuals) / max(1, len(data_residuals) - parameters)


class ScaledBothWays(Tracker):
    """The covariance's data part scaled by the reduced chi-square below 1 too."""

    def __init__(self, model, slices, settings=None, prior=None) -> None:
        super().__init__(model, slices, settings, prior)
        self.uncertainty = ScaledBothWaysUncertainty(self.settings, self.voids, self._solve, self._tube_radius)


class AbsenceResidual(Tracker):
    """Nodes inside the slab where the image shows no tube as residuals (module docstring)."""

    def _fit(self, data, c, b, summary, start, last):
        self._radii = self.voids.radii(c, [d.plane for d in data])
        return super()._fit(data, c, b, summary, start, last)

    def _residuals(self, data, sol, z, gate, keep=None):
        residuals, details = super()._residuals(data, sol, z, gate, keep)
        p = len(z)
        near_void = self.uncertainty.near_void(data, sol, z, self._radii)
        absent = []
        for i, d in enumerate(data):
            half = d.plane.thickness / 2.0 + self._tube_radius
            uv, offsets = project(d.plane, sol.positions)
            if keep is None:
                extent = (np.asarray(d.found.deficit.shape) - 1) * np.asarray(d.plane.pixel_spacing)
                in_view = np.all((uv >= 0.0) & (uv <= extent), axis=1)
                empty = in_view & ~near_void & ~self.uncertainty.shows_tube(d, uv)
                empty[0] = False  # the clamp
            else:
                empty = keep[i]["empty"]
            details[i]["empty"] = empty
            absent.append(np.where(empty, np.maximum(0.0, half - np.abs(offsets)), 0.0) / ABSENCE_SIGMA)
        return np.concatenate([residuals[:-p], *absent, residuals[-p:]]), details


class VoidPixels(Tracker):
    """The tracker fitting the voids' pixels too (``void_pattern``), as it is."""

    def __init__(self, model, slices, settings=None, prior=None) -> None:
        super().__init__(model, slices, dataclasses.replace(settings or TrackerSettings(), void_pattern=True), prior)


class OwnAcrossUncertainty(TipUncertainty):
    @staticmethod
    def no_narrower_across(tip_cov: np.ndarray, normal: np.ndarray, floor: float) -> np.ndarray:
        return tip_cov


class PixelsOwnAcross(VoidPixels):
    """The voids' pixels with their own covariance across the plane, not held to the features' fit's."""

    def __init__(self, model, slices, settings=None, prior=None) -> None:
        super().__init__(model, slices, settings, prior)
        self.uncertainty = OwnAcrossUncertainty(self.settings, self.voids, self._solve, self._tube_radius)


class PixelsAtImageNoise(VoidPixels):
    """The voids' pixels at the image's noise (``pixel_noise_scale`` 1, not 2)."""

    def __init__(self, model, slices, settings=None, prior=None) -> None:
        settings = dataclasses.replace(settings or TrackerSettings(), pixel_noise_scale=1.0)
        super().__init__(model, slices, settings, prior)


VARIANTS = (("the tracker as it is", Tracker), ("reduced chi-square both ways", ScaledBothWays),
            ("the tube's absence as a residual", AbsenceResidual), ("the voids' pixels (void_pattern)", VoidPixels),
            ("the voids' pixels, their own covariance across the plane", PixelsOwnAcross),
            ("the voids' pixels at the image's noise", PixelsAtImageNoise))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", type=int, default=50, help="shapes per current level (default 50)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    started, load = time.perf_counter(), os.getloadavg()[0]
    truth, nominal, solutions, drawn = scenes(args.seed, args.shapes)
    results: dict[str, dict[str, dict[int, dict]]] = {}
    for name in ROWS:
        k, setting = next((k, s) for k, s in enumerate(SETTINGS) if s.name == name)
        results[name] = {}
        for variant, tracker_class in VARIANTS:
            results[name][variant] = {}
            for level in LEVELS:
                truths = drawn[level] if setting.truths_from_prior else [(truth, s) for s in solutions[level]]
                rows = track_setting(setting, truths, nominal, setting_seed(args.seed, k, level), tracker_class)
                results[name][variant][round(level * 1000)] = summarise(rows)
            print(f"{name}, {variant}: done ({time.perf_counter() - started:.0f} s)", flush=True)
    lines = [
        "# Tracker changes tried",
        "",
        f"`PYTHONPATH=. python bench/tracking_trials.py --shapes {args.shapes} --seed {args.seed}`: the images "
        "of `bench/tracking.py`'s rows of the same names (the same seeds); the trials are in the script's "
        "docstring. In plane: the error's part in the coronal (x-z) plane; out of plane: |y|. The 95 % region: "
        "the x-z covariance's ellipse (chi^2, 2 degrees of freedom) and +-1.96 sigma of y.",
        "",
        "| setting | current (mA) | tracker | in-plane median / p95 (mm) | out-of-plane median / p95 (mm) "
        "| 95 % region holds the truth: in / out of plane | median sigma in / out (mm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in ROWS:
        for level in (round(v * 1000) for v in LEVELS):
            for variant, _ in VARIANTS:
                s = results[name][variant][level]
                lines.append(
                    f"| {name} | {level} | {variant} | {_fmt(s.get('in_median_mm'))} / {_fmt(s.get('in_p95_mm'))} "
                    f"| {_fmt(s.get('out_median_mm'))} / {_fmt(s.get('out_p95_mm'))} "
                    f"| {_fmt(100 * s['coverage_in'], 0)} % / {_fmt(100 * s['coverage_out'], 0)} % "
                    f"| {_fmt(s.get('sigma_in_median_mm'))} / {_fmt(s.get('sigma_out_median_mm'))} |"
                )
    published = json.loads(TRACKING_JSON.read_text()) if TRACKING_JSON.exists() else {}
    same = all(
        {k: v for k, v in results[name][VARIANTS[0][0]][level].items() if "ms" not in k}
        == {k: v for k, v in published.get(name, {}).get(str(level), {}).items() if "ms" not in k}
        for name in ROWS
        for level in results[name][VARIANTS[0][0]]
    )
    lines += [
        "",
        f"The rows of the tracker as it is {'equal' if same else 'differ from'} `tracking.json`'s (every figure "
        f"but the times). One run: load average {load:.1f} at the start, {time.perf_counter() - started:.0f} s; no "
        "timing is quoted.",
        "",
    ]
    args.output.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
