"""The sample sessions' truth model and measurement, and synthetic sessions made with them.

SYNTHETIC DATA (``bags/README.md``). The truth is the Kirchhoff rod of
``bench/reference/kirchhoff.py`` with each coil set a stiffer section of its real length
carrying its torque and weight spread along it, and a uniform rest curvature per case
(:func:`truth_shape`). A centreline is measured the way Section IV-D measures
(:func:`pick`): projected onto the image plane (x-z), ``PICKS`` points at even arc length
from the clamp to the tip, Gaussian noise per axis, each rounded to the centre of its
2.19 mm pixel (one grid phase per session), so that the picking error is one pixel RMS
in the plane. ``bags/make_sessions.py`` writes the six sample sessions with these;
``bench/fit_coverage.py`` and the tests draw more sessions the same way
(:func:`measured_sessions`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from bench.reference.kirchhoff import rod_with_sections_from_yaml, solve_reference
from magcath_ros.control.tracking import Picking
from magcath_ros.model.calibration import Observation, SessionData

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "msg_config" / "prototype.yaml"
COILS = ("proximal_axial", "proximal_side_x", "proximal_side_y", "distal_axial", "distal_side_x", "distal_side_y")
FIELD_T = (-3.0, 0.0, 0.0)  # 3 T, against the base x axis (Section IV-B)
SEED = 20160614
YOUNGS_MODULUS = 10.15e6  # Pa, the tube's modulus in the truth model (the paper's fitted value)
SECTION_LENGTHS = {"proximal": 18.55e-3, "distal": 19.05e-3}  # m, Section IV-A
# ASSUMPTION: copper windings and epoxy make a coil set's section 3 times as stiff as the bare tube.
SECTION_STIFFNESS = 3.0
# The picking of the sessions: 19 points at even arc length on 2.19 mm pixels (Section IV-C),
# one pixel RMS in the plane, noise and rounding together (magcath_ros.control.tracking).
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


def pick(
    centreline: Callable[[np.ndarray], np.ndarray],
    length: float,
    rng: np.random.Generator,
    phase: np.ndarray,
    picks: int = PICKS,
) -> np.ndarray:
    """Picked points (picks, 3) of a true centreline (arc lengths in m -> positions (., 3) m)
    of ``length`` (m): in-plane, noisy, on pixel centres, y = 0."""
    return PICKING.pick(centreline(np.linspace(0.0, length, picks)), rng, phase)


def measured_sessions(
    truths: Mapping[str, Sequence[tuple[Mapping[str, float], Callable[[np.ndarray], np.ndarray]]]],
    coil_names: Sequence[str],
    length: float,
    seed: int | Sequence[int],
    picks: int = PICKS,
) -> list[SessionData]:
    """Sessions measured from true shapes: ``truths[name]`` lists each step's currents (A)
    and its true centreline, a function of arc length (m) to positions (m, base frame), of
    ``length`` (m).
    Session i draws its grid phase and noise from ``default_rng([*seed, i])``, as
    ``bags/make_sessions.py`` does with its seed."""
    seeds = [seed] if isinstance(seed, int) else list(seed)
    out = []
    for i, (name, steps) in enumerate(truths.items()):
        rng = np.random.default_rng([*seeds, i])
        phase = PICKING.grid_phase(rng)
        obs = []
        for k, (currents, centreline) in enumerate(steps):
            c = np.array([currents.get(n, 0.0) for n in coil_names])
            measured = pick(centreline, length, rng, phase, picks)
            obs.append(Observation(k, c, np.asarray(FIELD_T), measured, not np.any(c)))
        out.append(SessionData(name, tuple(obs)))
    return out
