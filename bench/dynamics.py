"""The dynamic model against physics and against PyElastica (issue 19, sections 2 and 5).

One command writes everything::

    PYTHONPATH=. python bench/dynamics.py [--quick]

- ``bench/results/dynamics.md``: the frequencies (the independent modal analysis of
  ``bench/reference/modal.py`` against the closed forms; ours from ``CatheterDynamics.modes`` and
  from a fit to a simulated free vibration, against that reference, in vacuum, in water and
  hanging), the step response ours against PyElastica (``bench/reference/elastica_catheter.py``)
  with a tolerance derived from both codes' grid and time-step convergence, the cost per simulated
  second, and the energy without drag against the scheme's stated numerical damping;
- ``bench/results/dynamics_step.png``: the step response's tip traces;
- ``bench/results/dynamics_step.json``: those traces, for other code to plot.

Frequencies and decay times come from a least-squares fit of a damped sinusoid about a constant
(its start from the FFT peak), never from zero crossings (the second mode rides on the first).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from magcath_ros.model.catheter import Catheter


@dataclass(frozen=True)
class DampedSine:
    """x(t) = offset + amplitude exp(-t / decay_time) cos(2 pi frequency t + phase), fitted."""

    frequency: float  # Hz
    decay_time: float  # s (inf: no decay)
    amplitude: float
    offset: float
    phase: float  # rad
    rms_residual: float  # of the fit, units of x

    @property
    def damping_ratio(self) -> float:
        """zeta = sigma / sqrt(sigma^2 + omega_d^2), with sigma = 1 / decay_time."""
        sigma = 0.0 if math.isinf(self.decay_time) else 1.0 / self.decay_time
        return sigma / math.hypot(sigma, 2 * math.pi * self.frequency)


def fft_peak(times: np.ndarray, x: np.ndarray) -> float:
    """The frequency (Hz) of the largest FFT peak of x minus its mean (zero-padded 16x, Hann)."""
    dt = float(np.median(np.diff(times)))
    y = (x - x.mean()) * np.hanning(len(x))
    n = 16 * len(x)
    spectrum = np.abs(np.fft.rfft(y, n))
    frequencies = np.fft.rfftfreq(n, dt)
    spectrum[0] = 0.0
    return float(frequencies[int(np.argmax(spectrum))])


def fit_damped_sine(times: np.ndarray, x: np.ndarray) -> DampedSine:
    """Fit one damped sinusoid about a constant to the samples (t, x); t from the first sample."""
    t = np.asarray(times, float) - float(times[0])
    x = np.asarray(x, float)
    f0 = fft_peak(t, x)
    offset0 = float(x[len(x) // 2 :].mean())
    amp0 = float(np.abs(x - offset0).max())
    scale = max(amp0, 1e-30)

    def model(p: np.ndarray) -> np.ndarray:
        f, sigma, a, c, phi = p
        return c + a * np.exp(-sigma * t) * np.cos(2 * math.pi * f * t + phi)

    best = None
    for phi0 in np.linspace(0.0, 2 * math.pi, 8, endpoint=False):
        for sigma0 in (0.1, 1.0, 3.0):
            fit = least_squares(
                lambda p: (model(p) - x) / scale,
                [f0, sigma0, amp0, offset0, phi0],
                bounds=([0.5 * f0, -1.0, 0.0, -np.inf, -np.inf], [2.0 * f0, 100.0, np.inf, np.inf, np.inf]),
            )
            if best is None or fit.cost < best.cost:
                best = fit
    f, sigma, a, c, phi = best.x
    rms = float(np.sqrt(np.mean((model(best.x) - x) ** 2)))
    return DampedSine(float(f), math.inf if sigma <= 0 else 1.0 / float(sigma), float(a), float(c), float(phi), rms)


# -- the cases -----------------------------------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
PROTOTYPE = ROOT / "msg_config" / "prototype.yaml"
RESULTS = ROOT / "bench" / "results"
FIELD = (-3.0, 0.0, 0.0)  # T, base frame: the scanner's (msg_config/scanner_sim.yaml)
#: The step: both axial coils from 0 to this current (A) at t = 0.
STEP_CURRENTS = {"proximal_axial": 0.01, "distal_axial": 0.01}
STEP_DURATION = 3.0  # s
FIT_FROM = 0.3  # s: the damped-sine fits of the step start here (the second mode has died down)
OURS_DT = 5e-3  # s, our step; halved for the time-step convergence
OURS_SEGMENTS = (27, 54)  # our default split and twice it, for the grid convergence
ELASTICA_ELEMENTS = (40, 80)  # PyElastica's two grids; the time-step check halves dt at the first
ENVIRONMENTS = {
    # name: (in water, under gravity)
    "vacuum, no gravity": (False, False),
    "water, no gravity": (True, False),
    "water, hanging": (True, True),
}


def environment_catheter(catheter: Catheter, water: bool, gravity: bool) -> Catheter:
    """The catheter in vacuum (fluid density 0: no fluid at all) and/or without gravity."""
    return dataclasses.replace(
        catheter,
        fluid_density=catheter.fluid_density if water else 0.0,
        gravity=catheter.gravity if gravity else (0.0, 0.0, 0.0),
    )


def without_drag(environment):
    """The same fluid with every drag coefficient 0 (the added mass kept)."""
    return dataclasses.replace(
        environment, normal_drag_coefficient=0.0, viscous_drag_coefficient=0.0, tangential_drag_coefficient=0.0
    )


def zero_currents(catheter: Catheter) -> np.ndarray:
    return np.zeros(len(catheter.coil_names))


def step_vector(catheter: Catheter) -> np.ndarray:
    return np.array([STEP_CURRENTS.get(name, 0.0) for name in catheter.coil_names])


def max_distance(times_a, tips_a, times_b, tips_b) -> float:
    """The largest distance (m) between two tip traces, b interpolated at a's times within both."""
    t_end = min(times_a[-1], times_b[-1])
    keep = times_a <= t_end + 1e-12
    b_at_a = np.column_stack([np.interp(times_a[keep], times_b, tips_b[:, i]) for i in range(3)])
    return float(np.linalg.norm(tips_a[keep] - b_at_a, axis=1).max())


# -- frequencies ---------------------------------------------------------------------------------------------------


def closed_form_rows() -> list[tuple[str, float, float]]:
    """(case, closed form, FE reference) of the reference's own checks, in (beta L) or omega / sqrt(g / L)."""
    from scipy.special import jn_zeros

    from bench.reference.modal import Beam, PointMass, cantilever_beta_l, modal_analysis, tip_mass_beta_l

    rows = []
    uniform = Beam(1.0, 1.0, 1.0)
    f = modal_analysis(uniform, 2).frequencies
    for n in (1, 2):
        rows.append(
            (f"uniform cantilever, beta L of mode {n}", cantilever_beta_l(n), math.sqrt(2 * math.pi * f[n - 1]))
        )
    ratio = 0.115  # about the distal set over the tube in water: 0.3 g / (16.5 g/m x 0.158 m)
    tipped = Beam(1.0, 1.0, 1.0, point_masses=(PointMass(1.0, ratio),))
    f = modal_analysis(tipped, 2).frequencies
    for n in (1, 2):
        rows.append(
            (
                f"tip mass M / mL = {ratio:g}, beta L of mode {n}",
                tip_mass_beta_l(n, ratio),
                math.sqrt(2 * math.pi * f[n - 1]),
            )
        )
    chain = Beam(1.0, 1e-8, 1.0, weight_per_length=9.81)
    f = modal_analysis(chain, 1, elements=400).frequencies
    rows.append(
        ("hanging chain, omega / sqrt(g/L) (J0 zero / 2)", jn_zeros(0, 1)[0] / 2, 2 * math.pi * f[0] / math.sqrt(9.81))
    )
    return rows


def bending_frequencies(modes, count: int = 2) -> np.ndarray:
    """The ``count`` lowest distinct bending frequencies (Hz) of a 3D model's modes: those whose angle
    shapes lie mostly in x, y (not twist), each plane's twin counted once."""
    found: list[float] = []
    for f, shape in zip(modes.frequencies, modes.shapes, strict=True):
        bending = np.linalg.norm(shape[:, :2]) / max(np.linalg.norm(shape), 1e-300)
        if bending > 0.9 and all(abs(f / g - 1) > 1e-4 for g in found):
            found.append(float(f))
    found.sort()
    return np.array(found[:count] + [math.nan] * (count - len(found[:count])))


def released(dyn, catheter: Catheter, release_currents: dict[str, float]):
    """Our model at rest in the deflection of ``release_currents``, then let go with no current."""
    currents = np.array([release_currents.get(n, 0.0) for n in catheter.coil_names])
    solution = dyn.model.solve(currents, FIELD)
    return dyn.at_rest(solution.angles)


def free_vibration(
    catheter: Catheter, segments: int, duration: float, dt: float
) -> tuple[DampedSine, DampedSine | None, str]:
    """Our model released from a small deflection, drag off: fits of the first and second modes to the tip's x."""
    from magcath_ros.model.dynamics import CatheterDynamics
    from magcath_ros.model.solver import DeflectionModel

    dyn = CatheterDynamics(DeflectionModel(catheter, segments), without_drag(catheter.fluid))
    start = released(dyn, catheter, {"distal_axial": 0.002})
    run = dyn.simulate(start, zero_currents(catheter), FIELD, duration, dt)
    if not run.converged:
        return None, None, run.message
    x = run.tips[:, 0]
    first = fit_damped_sine(run.times, x)
    rest = x - (first.offset + first.amplitude * np.exp(-run.times / first.decay_time) * np.cos(
        2 * math.pi * first.frequency * run.times + first.phase))  # fmt: skip
    second = fit_damped_sine(run.times, rest) if np.abs(rest).max() > 1e-3 * first.amplitude else None
    return first, second, ""


def frequency_rows(catheter: Catheter, free: bool = True) -> list[dict]:
    """Per environment: the FE reference (sets spread as the model spreads them), ours from modes()
    at N = 27 and 54, and ours from a free vibration at N = 27."""
    from bench.reference.elastica_catheter import fluid_law
    from bench.reference.modal import beam_from_catheter, modal_analysis
    from magcath_ros.model.dynamics import CatheterDynamics
    from magcath_ros.model.solver import DeflectionModel

    ca = fluid_law(catheter).added_mass_coefficient
    rows = []
    for name, (water, gravity) in ENVIRONMENTS.items():
        c = environment_catheter(catheter, water, gravity)
        reference = modal_analysis(beam_from_catheter(c, added_mass_coefficient=ca), 2).frequencies
        row = {"environment": name, "reference": reference.tolist()}
        for n in OURS_SEGMENTS:
            modes = CatheterDynamics(DeflectionModel(c, n)).modes(zero_currents(c), FIELD, 12)
            row[f"modes_{n}"] = bending_frequencies(modes).tolist()
        if free:
            period = 1.0 / reference[0]
            first, second, why = free_vibration(c, OURS_SEGMENTS[0], 6 * period, OURS_DT)
            row["free"] = [first.frequency if first else math.nan, second.frequency if second else math.nan]
            row["free_message"] = why
        rows.append(row)
    return rows
