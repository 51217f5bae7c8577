"""Estimating the material and rest-shape parameters from sessions (Section V-B, and beyond).

Liu et al. estimate "a single Young's modulus ... for all cases, whereas separate
virtual external forces were estimated for each of the individual cases" (footnote 8),
from "four experimental data points selected from each case together with the
corresponding rest shapes", "by minimizing the errors between the actual deflection
and the estimated deflection, including the tip deflection errors and the shape
estimation errors" (Section V-B). :func:`fit` does that by default, and fits more when
asked, by bounded Levenberg-Marquardt (:mod:`magcath_ros.model.levenberg_marquardt`):

* **What is fitted** (``groups``, :mod:`magcath_ros.model.fit_parameters`): ``modulus``
  (one E for all sessions, 1-50 MPa), ``forces`` (the paper's virtual tip force per
  session), ``sections`` (the coil sections' stiffness factor: one shared by all sections
  by default, ``sections="per-set"`` for one each) and ``rest-curvature`` (per session,
  uniform or ``rest_pieces`` pieces). The default is the paper's ``modulus, forces``.
  One shared factor is the default because the sample sessions cannot tell two apart:
  fitted separately, each one's interval holds the other's value, and the information
  criterion prefers the shared one (``bench/results/sessions.md``).
* **Steps, residuals, Jacobian** (:mod:`magcath_ros.model.fit_problem`): the rest step and
  ``steps`` others per session, the rest held out; in the image plane, each pick's offset
  from the model's centreline, and the tip's difference (Section IV-D) counted
  ``1 + tip_weight`` times; forward differences of warm-started solves.
* **Intervals** (:mod:`magcath_ros.model.fit_uncertainty`): the picking noise carried
  through those residuals, the bias that the model's discretisation causes, and the
  scatter between steps where it exceeds what picking noise explains (a model
  discrepancy, judged with the sessions' agreement about the shared parameters as
  one family at a stated false-alarm rate). The naive s^2 (J^T J)^-1 is kept as
  ``std_plain`` for comparison only: in ``bench/fit_coverage.py`` and
  ``bench/fit_coverage_sessions.py`` its 95 % interval of E covers the truth far less often.
* **Model comparison** (:mod:`magcath_ros.model.fit_comparison`): the paper's point sets
  with forces against sections with forces or rest curvature, on the same steps, by
  residual, held-out errors and BIC.
* **Residual check** (:func:`check_residual`): the fit's residual against the picking
  noise the measured points themselves show (:func:`measurement_noise`); when it is far
  above it, the likely cause is named: a force axis left out, steps that disagree, or a
  model that does not describe the shapes.

No ROS imports; SI units in the results (Pa, N, m, 1/m).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from magcath_ros.model.catheter import Catheter
from magcath_ros.model.evaluation import IMAGE_PLANE_AXES, StepErrors, match_measured, project, step_errors
from magcath_ros.model.fit_parameters import (
    DEFAULT_GROUPS,
    MODULUS_BOUNDS,
    Parameterisation,
    with_parameters,
)
from magcath_ros.model.fit_problem import RESIDUAL_UNIT, FitProblem, Observation, SessionData, predict, select_steps
from magcath_ros.model.fit_uncertainty import Parameter, uncertainty
from magcath_ros.model.levenberg_marquardt import least_squares
from magcath_ros.model.solver import DeflectionModel, Solution

__all__ = [
    "MODULUS_BOUNDS",
    "FitResult",
    "Observation",
    "Parameter",
    "SessionData",
    "evaluate_all",
    "fit",
    "predict",
    "select_steps",
    "with_parameters",
]


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit` found. ``errors[session][index]`` are the Section IV-D errors of
    every step at the fitted parameters; ``used``/``held_out`` the step indices.
    ``youngs_modulus`` is ``None`` when the modulus was not fitted."""

    youngs_modulus: Parameter | None
    tip_forces: dict[str, np.ndarray]  # session -> (3,) N, base frame
    parameters: tuple[Parameter, ...]
    covariance: np.ndarray  # (n, n) SI units
    residual_rms: float  # m, per measured coordinate (FitProblem.rms)
    cost: float
    evaluations: int
    success: bool
    message: str
    warnings: tuple[str, ...]
    used: dict[str, tuple[int, ...]]
    held_out: dict[str, tuple[int, ...]]
    errors: dict[str, dict[int, StepErrors]] = field(default_factory=dict)
    solutions: dict[str, dict[int, Solution]] = field(default_factory=dict, repr=False)
    groups: tuple[str, ...] = DEFAULT_GROUPS
    catheters: dict[str, Catheter] = field(default_factory=dict, repr=False)  # session -> fitted catheter
    shared: Catheter | None = field(default=None, repr=False)  # the session-independent fitted catheter
    residual_sum_of_squares: float = float("nan")  # mm^2, of the fit's residuals
    residual_count: int = 0
    observation_count: int = 0  # independent measured coordinates behind the residuals

    def catheter(self, base: Catheter, session: str | None = None) -> Catheter:
        """The fitted catheter of ``session``, or the session-independent one (fitted modulus and
        section stiffness, ``base``'s tip force and rest curvature) without a session."""
        if session is not None:
            return self.catheters[session]
        return self.shared if self.shared is not None else base


def fit(
    base: Catheter,
    sessions: Sequence[SessionData],
    *,
    steps: int = 4,
    segments: int = 27,
    scheme: str = "midpoint",
    groups: Sequence[str] | str = DEFAULT_GROUPS,
    force_axes: str = "x",
    curvature_axes: str = "y",
    rest_pieces: int = 1,
    sections: str = "shared",
    tip_weight: float = 1.0,
    initial_modulus: float | None = None,
    plane_axes: Sequence[int] = IMAGE_PLANE_AXES,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit the parameter ``groups`` to the sessions (module docstring).

    ``initial_modulus`` (Pa) defaults to the catheter's, clipped into the bounds. Raises
    ``ValueError`` for no sessions, a session without a rest step, an unknown group, bad
    axes, or ``sections`` on a catheter without coil sections.
    """
    if not sessions:
        raise ValueError("no sessions to fit")
    parameters = Parameterisation(
        base, [s.name for s in sessions], groups,
        force_axes=force_axes, curvature_axes=curvature_axes, rest_pieces=rest_pieces, sections=sections,
    )  # fmt: skip
    used, held = {}, {}
    for s in sessions:
        try:
            used[s.name], held[s.name] = select_steps(s.steps, steps)
        except ValueError as exc:
            raise ValueError(f"session {s.name}: {exc}") from None
    problem = FitProblem(parameters, sessions, used, segments, scheme, tip_weight, plane_axes, progress)
    rest_tips = [next(o for o in problem.steps[s.name] if o.is_rest).measured[-1] for s in sessions]
    x0 = parameters.initial(rest_tips, initial_modulus)
    lower, upper = parameters.bounds
    result = least_squares(problem.residuals, problem.jacobian, x0, lower, upper)
    x, r, J = result.x, result.r, result.J
    estimates, cov, warnings, x = uncertainty(problem, x, J, r)
    if problem.failures:
        warnings.append(f"{len(problem.failures)} solve(s) did not converge during the fit, e.g. {problem.failures[0]}")
    names = [s.name for s in sessions]
    modulus = next((p for p in estimates if p.name == "youngs_modulus"), None)
    fitted = FitResult(
        youngs_modulus=modulus,
        tip_forces={n: parameters.tip_force(x, k) for k, n in enumerate(names)},
        parameters=tuple(estimates),
        covariance=cov,
        residual_rms=problem.rms(r) * RESIDUAL_UNIT,
        cost=float(result.cost),
        evaluations=problem.evaluations,
        success=bool(result.success),
        message=str(result.message),
        warnings=tuple(warnings),
        used=used,
        held_out=held,
        groups=parameters.groups,
        catheters={n: parameters.catheter(x, k) for k, n in enumerate(names)},
        shared=parameters.shared_catheter(x),
        residual_sum_of_squares=float(r @ r),
        residual_count=len(r),
        observation_count=problem.observation_count(),
    )
    errors, solutions = evaluate_all(fitted, base, sessions, segments, scheme, plane_axes)
    return dataclasses.replace(fitted, errors=errors, solutions=solutions)


def evaluate_all(
    fitted: FitResult,
    base: Catheter,
    sessions: Sequence[SessionData],
    segments: int,
    scheme: str,
    plane_axes: Sequence[int] = IMAGE_PLANE_AXES,
) -> tuple[dict[str, dict[int, StepErrors]], dict[str, dict[int, Solution]]]:
    """The Section IV-D errors of every step of every session at the fitted parameters."""
    errors: dict[str, dict[int, StepErrors]] = {}
    solutions: dict[str, dict[int, Solution]] = {}
    for s in sessions:
        model = DeflectionModel(fitted.catheter(base, s.name), segments, scheme)
        sols = predict(model, s.steps)
        errors[s.name] = {
            o.index: step_errors(o.measured, sol.positions, model.arc_lengths, plane_axes)
            for o, sol in zip(s.steps, sols, strict=True)
        }
        solutions[s.name] = {o.index: sol for o, sol in zip(s.steps, sols, strict=True)}
    return errors, solutions


# -- judging a fit's residual against the noise the data show -------------------------

#: A fit is sound when its residual RMS is at most this many times the picking noise.
RESIDUAL_NOISE_LIMIT = 2.0
_NOISE_FLOOR = 1.0e-6  # m: below this a residual is numerical, whatever the noise estimate
_FIRST_ORDER = 0.01  # a force column this much smaller than the largest is taken as no first-order effect
_D4 = np.array([1.0, -4.0, 6.0, -4.0, 1.0])  # fourth difference: var = 70 sigma^2 for white noise
_MAD_TO_STD = 1.0 / 0.6744897501960817  # a Gaussian's std over its median absolute deviation


def measurement_noise(sessions: Sequence[SessionData], plane_axes: Sequence[int] = IMAGE_PLANE_AXES) -> float:
    """The picking noise of the measured points (m, std per image-plane component).

    From the data alone: the fourth differences of successive picked points cancel a
    smooth centreline (to O(h^4)) and leave 70 times the noise variance; their median
    absolute value makes the estimate robust to the odd kink. Assumes points picked at
    roughly even spacing along the catheter. NaN with fewer than 5 points per shape.
    """
    values = [
        np.apply_along_axis(lambda c: np.convolve(c, _D4, mode="valid"), 0, project(o.measured, plane_axes)).ravel()
        for s in sessions
        for o in s.steps
        if len(o.measured) >= len(_D4)
    ]
    if not values:
        return float("nan")
    return float(np.median(np.abs(np.concatenate(values))) * _MAD_TO_STD / np.sqrt(np.sum(_D4**2)))


@dataclass(frozen=True)
class ResidualCheck:
    """A fit's residual against the picking noise the measured points show (m).

    ``residual_rms`` is the RMS per image-plane component of the differences at the
    segment end points 1..N over the steps used in the fit; ``noise`` the estimate of
    :func:`measurement_noise`; the fit is ``consistent`` when the residual is at most
    ``limit`` times the noise. When it is not, ``warnings`` say so and name the likely
    causes: a force axis the fit left out (with about the residual fitting it would
    leave, ``with_all_axes_rms``, from one Gauss-Newton step), steps that disagree with
    the others, or a model that does not describe the shapes.
    """

    noise: float
    residual_rms: float
    limit: float
    step_rms: dict[str, dict[int, float]]
    with_all_axes_rms: float | None = None
    warnings: tuple[str, ...] = ()

    @property
    def ratio(self) -> float:
        return self.residual_rms / max(self.noise, _NOISE_FLOOR) if np.isfinite(self.noise) else float("nan")

    @property
    def consistent(self) -> bool:
        """True unless the residual is far above the noise (also True when the noise is unknown)."""
        return not (self.ratio > self.limit)

    def summary(self) -> str:
        if not np.isfinite(self.noise):
            return "residual check: the measured shapes have too few points to estimate their noise"
        verdict = "explained by the picking noise" if self.consistent else "FAR ABOVE the picking noise"
        return (
            f"residual {self.residual_rms * 1e3:.3f} mm per component at the segment end points, "
            f"{self.ratio:.2f} times the picking noise the data show ({self.noise * 1e3:.3f} mm): {verdict}"
        )

    def to_dict(self) -> dict:
        return {
            "noise": float(self.noise),
            "residual_rms": float(self.residual_rms),
            "ratio": float(self.ratio),
            "limit": float(self.limit),
            "consistent": bool(self.consistent),
            "with_all_force_axes_rms": None if self.with_all_axes_rms is None else float(self.with_all_axes_rms),
            "step_rms": {name: {int(i): float(v) for i, v in steps.items()} for name, steps in self.step_rms.items()},
            "units": "m",
        }


def check_residual(
    result: FitResult,
    base: Catheter,
    sessions: Sequence[SessionData],
    segments: int,
    scheme: str,
    force_axes: str,
    *,
    plane_axes: Sequence[int] = IMAGE_PLANE_AXES,
    limit: float = RESIDUAL_NOISE_LIMIT,
) -> ResidualCheck:
    """Judge ``result`` (of :func:`fit` with these arguments) against the data's noise.

    See :class:`ResidualCheck`. Uses the fit's own solutions; to name a left-out force
    axis (a fit of the modulus and the rest forces only), a finite-difference Jacobian
    with every force axis (four solves per used step more).
    """
    noise = measurement_noise(sessions, plane_axes)
    step_rms: dict[str, dict[int, float]] = {}
    differences = []
    for s in sessions:
        arcs = DeflectionModel(result.catheter(base, s.name), segments, scheme).arc_lengths
        step_rms[s.name] = {}
        for o in s.steps:
            if o.index not in result.used[s.name]:
                continue
            d = (match_measured(o.measured, arcs, plane_axes) - project(result.solutions[s.name][o.index].positions,
                                                                        plane_axes))[1:]  # fmt: skip
            differences.append(d.reshape(-1))
            step_rms[s.name][o.index] = float(np.sqrt(np.mean(d**2)))
    residual_rms = float(np.sqrt(np.mean(np.concatenate(differences) ** 2)))
    check = ResidualCheck(noise, residual_rms, limit, step_rms)
    if check.consistent:
        return check
    warnings = [f"the fit does not explain the data: {check.summary()}"]
    with_all, axes_warning = None, ""
    if set(result.groups) == {"modulus", "forces"}:
        with_all, axes_warning = _omitted_axes(result, base, sessions, segments, scheme, plane_axes, force_axes)
    if axes_warning:
        warnings.append(axes_warning)
        if with_all is not None and with_all <= limit * max(noise, _NOISE_FLOOR):  # the axes explain it all
            return dataclasses.replace(check, with_all_axes_rms=with_all, warnings=tuple(warnings))
    steps = sorted(((v, name, i) for name, rows in step_rms.items() for i, v in rows.items()), reverse=True)
    median = float(np.median([v for v, _, _ in steps]))
    odd = [(v, name, i) for v, name, i in steps if v > limit * max(noise, _NOISE_FLOOR) and v > 2.0 * median][:3]
    if odd:
        listed = ", ".join(f"{name} step {i} ({v * 1e3:.2f} mm)" for v, name, i in odd)
        warnings.append(
            f"steps that disagree with the others: {listed}, against a median step RMS of {median * 1e3:.2f} mm "
            "(a shape picked wrongly, or a step the model does not describe)"
        )
    if not axes_warning and not odd:
        warnings.append(
            "every step is off by more than the noise: the model does not describe these shapes "
            "(unmodelled effects, e.g. the coils' own length and stiffness, or the rest curvature)"
        )
    return dataclasses.replace(check, with_all_axes_rms=with_all, warnings=tuple(warnings))


def _omitted_axes(
    result: FitResult,
    base: Catheter,
    sessions: Sequence[SessionData],
    segments: int,
    scheme: str,
    plane_axes: Sequence[int],
    force_axes: str,
) -> tuple[float | None, str]:
    """(RMS per measured coordinate with every force axis fitted, by one Gauss-Newton step
    from the fit; a warning naming the left-out axes that would lower it markedly, or "")."""
    omitted = [a for a in "xyz" if a not in force_axes]
    if not omitted or result.youngs_modulus is None:
        return None, ""
    names = [s.name for s in sessions]
    parameters = Parameterisation(base, names, ("modulus", "forces"), force_axes="xyz")
    problem = FitProblem(parameters, sessions, result.used, segments, scheme, 0.0, plane_axes)
    problem.cache = {s.name: [result.solutions[s.name].get(o.index) for o in problem.steps[s.name]] for s in sessions}
    values = {"youngs_modulus": result.youngs_modulus.value}
    for name in names:
        values.update({f"tip_force_{a}[{name}]": float(result.tip_forces[name][i]) for i, a in enumerate("xyz")})
    x = np.array([spec.variable(values[spec.name]) for spec in parameters.specs])
    r = problem.residuals(x) * RESIDUAL_UNIT
    J = problem.jacobian(x) * RESIDUAL_UNIT
    points = problem.point_rows()
    column = {spec.name: j for j, spec in enumerate(parameters.specs)}
    force_cols = [column[f"tip_force_{a}[{name}]"] for name in names for a in "xyz"]
    # A component the shapes do not depend on to first order (y, out of the image plane, for
    # planar shapes) has a column of finite-difference noise: a linear step along it means nothing.
    scale = max(float(np.linalg.norm(J[points, c])) for c in force_cols)
    sensitive = {c for c in force_cols if np.linalg.norm(J[points, c]) >= _FIRST_ORDER * scale}
    omitted = [a for a in omitted if any(column[f"tip_force_{a}[{name}]"] in sensitive for name in names)]
    if not omitted:
        return None, ""

    def rms_with(axes: str) -> float:
        cols = [column["youngs_modulus"]] + [
            c for name in names for a in axes if (c := column[f"tip_force_{a}[{name}]"]) in sensitive
        ]
        step, *_ = np.linalg.lstsq(J[np.ix_(points, cols)], -r[points], rcond=None)
        return problem.rms(r + J[:, cols] @ step)

    fitted = rms_with(force_axes)
    helpful = [a for a in omitted if rms_with(force_axes + a) <= 0.75 * fitted]
    with_all = rms_with("xyz")
    if not helpful:
        return with_all, ""
    axes = "".join(sorted(force_axes + "".join(helpful), key="xyz".index))
    several = len(helpful) > 1
    return with_all, (
        f"the rest force's {' and '.join(helpful)} component{'s were' if several else ' was'} left out "
        f"(--force-axes {force_axes}): fitting {'them' if several else 'it'} too (--force-axes {axes}) would "
        f"bring the fit's residual from {fitted * 1e3:.3f} mm to about {rms_with(axes) * 1e3:.3f} mm"
    )
