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

from bench.reference.kirchhoff import rod_with_sections_from_yaml, solve_reference  # noqa: E402
from magcath_ros.control.tracking import Picking  # noqa: E402
from magcath_ros.sessions import StepRecord, write_session  # noqa: E402

CONFIG = ROOT / "msg_config" / "prototype.yaml"
COILS = ("proximal_axial", "proximal_side_x", "proximal_side_y", "distal_axial", "distal_side_x", "distal_side_y")
FIELD_T = (-3.0, 0.0, 0.0)  # 3 T, against the base x axis (Section IV-B)
SEED = 20160614
YOUNGS_MODULUS = 10.15e6  # Pa, the tube's modulus in the truth model (the paper's fitted value)
SECTION_LENGTHS = {"proximal": 18.55e-3, "distal": 19.05e-3}  # m, Section IV-A
# ASSUMPTION: copper windings and epoxy make a coil set's section 3 times as stiff as the bare tube.
SECTION_STIFFNESS = 3.0
# The picking of Section IV-D (magcath_ros.control.tracking, which the scanner simulator shares):
# 19 points on 2.19 mm pixels, with Gaussian noise per axis such that, with the pixel rounding
# (PIXEL^2 / 12 per axis), the picking error is one pixel RMS in the plane.
PICKING = Picking()
PIXEL, PICKS, NOISE = PICKING.pixel, PICKING.picks, PICKING.noise
RAMP_A = (0.05, 0.10, 0.15, 0.20)  # gradually increased currents up to the 200 mA limit

# Case -> (first coil, its sign, second coil, its sign, rest curvature about body y in 1/m).
# Signs as in Section V-A; the rest curvatures are this generator's choice.
CASES: dict[str, tuple[str, int, str, int, float]] = {
    "case_1a": ("proximal_axial", +1, "distal_axial", +1, 0.6),
    "case_1b": ("proximal_axial", -1, "distal_axial", +1, -0.4),
    "case_1c": ("proximal_axial", +1, "distal_axial", -1, 0.8),
    "case_1d": ("proximal_axial", -1, "distal_axial", -1, -0.7),
    "case_2a": ("distal_axial", +1, "distal_side_x", +1, 0.5),
    "case_2b": ("distal_axial", +1, "distal_side_x", -1, -0.3),
}


def case_steps(name: str) -> list[dict[str, float]]:
    """The coil currents (A) of each step of a case; step 0 is the rest shape.

    Group 1: the first axial coil ramps to 200 mA, then the second with the first held.
    Group 2: the distal axial coil goes to 100 and 200 mA, then, held at 200 mA, the
    distal side pair (net moment along the local x axis, coil ``distal_side_x``) ramps.
    """
    first, s1, second, s2, _ = CASES[name]
    ramp1 = (0.10, 0.20) if name.startswith("case_2") else RAMP_A
    steps = [{}]
    steps += [{first: s1 * a} for a in ramp1]
    steps += [{first: s1 * ramp1[-1], second: s2 * a} for a in RAMP_A]
    return steps


def truth_shape(name: str, currents: dict[str, float], initial=None):
    """The higher-fidelity rod's equilibrium for one step (a ReferenceSolution)."""
    curvature = CASES[name][4]
    spec = rod_with_sections_from_yaml(
        CONFIG,
        currents,
        FIELD_T,
        SECTION_LENGTHS,
        SECTION_STIFFNESS,
        youngs_modulus=YOUNGS_MODULUS,
        rest_curvature=(0.0, curvature, 0.0),
        tip_force=(0.0, 0.0, 0.0),
        tip_moment=(0.0, 0.0, 0.0),
    )
    sol = solve_reference(spec, rtol=1e-9, initial=initial)
    if not sol.converged:
        raise RuntimeError(f"{name} {currents}: the reference rod did not converge: {sol.message}")
    return sol


def pick(sol, rng: np.random.Generator, phase: np.ndarray) -> np.ndarray:
    """Picked points (PICKS, 3) of a true centreline: in-plane, noisy, on pixel centres, y = 0."""
    return PICKING.pick(sol.positions(np.linspace(0.0, sol.spec.length, PICKS)), rng, phase)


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
            records.append(StepRecord(currents=currents, field=FIELD_T, measured=pick(last, rng, phase)))
        out = write_session(args.out_dir / f"{name}.mcap", records, COILS)
        truth["cases"][name] = {
            "rest_curvature": [0.0, CASES[name][4], 0.0],
            "steps_mA": [{k: round(v * 1e3, 3) for k, v in c.items()} for c in case_steps(name)],
        }
        print(f"wrote {out} ({out.stat().st_size} bytes, {len(records)} steps)", file=sys.stderr)
    with open(args.out_dir / "sessions_truth.yaml", "w") as stream:
        yaml.safe_dump(truth, stream, sort_keys=False)


if __name__ == "__main__":
    main()
