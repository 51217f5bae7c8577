"""Write the six synthetic experiment sessions ``bags/case_1a.mcap`` .. ``bags/case_2b.mcap``.

SYNTHETIC DATA. The excitation cases are those of Section V-A of Liu et al. (IEEE TBME);
the "measured" centrelines are not MRI data. They come from an independent,
higher-fidelity model than magcath_ros's: the Kirchhoff rod of
``bench/reference/kirchhoff.py`` (a continuum rod solved as a boundary value problem)
with

* each coil set a stiffer section of its real length (18.55 mm proximal, 19.05 mm
  distal, Section IV-A) ending at the set's position, carrying the set's magnetic
  torque and weight spread along that length;
* a rest curvature that differs per case (the paper's rest shapes differ per day,
  Section V-B), constant along the rod, in the image plane;

and then sampled the way Section IV-D measures: the centreline is projected onto the
image plane (x-z, the plane of the planar cases), ``PICKS`` points are picked at even
arc length from the clamp to the tip, each pick gets Gaussian noise and is rounded to
the centre of its 2.19 mm pixel (a random grid phase per session), so that the picking
error is one pixel RMS in the plane.

Everything is seeded: running this script again writes the same files. The truth
(modulus, section stiffness, curvatures, noise) goes to ``bags/sessions_truth.yaml``.

Usage::

    python bags/make_sessions.py [--out-dir bags]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.synthetic import (  # noqa: E402
    CASES,
    COILS,
    FIELD_T,
    NOISE,
    PICKING,
    PICKS,
    PIXEL,
    SECTION_LENGTHS,
    SECTION_STIFFNESS,
    SEED,
    YOUNGS_MODULUS,
    case_steps,
    pick,
    truth_shape,
)
from magcath_ros.sessions import StepRecord, write_session  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    truth: dict = {
        "note": "SYNTHETIC sessions written by bags/make_sessions.py; the truth model is bench/reference/kirchhoff.py",
        "youngs_modulus": YOUNGS_MODULUS,
        "section_lengths": SECTION_LENGTHS,
        "section_stiffness_factor": SECTION_STIFFNESS,
        "field": list(FIELD_T),
        "pixel": PIXEL,
        "noise_per_axis": NOISE,
        "picks": PICKS,
        "seed": SEED,
        "cases": {},
    }
    for i, name in enumerate(CASES):
        rng = np.random.default_rng([SEED, i])
        phase = PICKING.grid_phase(rng)
        records, last = [], None
        for currents in case_steps(name):
            last = truth_shape(name, currents, initial=last)
            measured = pick(last.positions, last.spec.length, rng, phase)
            records.append(StepRecord(currents=currents, field=FIELD_T, measured=measured))
        out = write_session(args.out_dir / f"{name}.mcap", records, COILS, overwrite=True)
        truth["cases"][name] = {
            "rest_curvature": [0.0, CASES[name][4], 0.0],
            "steps_mA": [{k: round(v * 1e3, 3) for k, v in c.items()} for c in case_steps(name)],
        }
        print(f"wrote {out} ({out.stat().st_size} bytes, {len(records)} steps)", file=sys.stderr)
    with open(args.out_dir / "sessions_truth.yaml", "w") as stream:
        yaml.safe_dump(truth, stream, sort_keys=False)


if __name__ == "__main__":
    main()
