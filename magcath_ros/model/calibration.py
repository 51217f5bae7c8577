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
  fitted separately they come out 3.6 (95 %: 2.4-5.2) and 3.0 (1.9-4.6), shared 3.3
  (2.1-5.2), and the information criterion prefers the shared one.
* **Steps, residuals, Jacobian** (:mod:`magcath_ros.model.fit_problem`): the rest step and
  ``steps`` others per session, the rest held out; image-plane differences at the
  segment end points (Section IV-D) with the tip counted ``1 + tip_weight`` times;
  forward differences of warm-started solves.
* **Intervals** (:mod:`magcath_ros.model.fit_uncertainty`): the picking noise carried
  through the matching of picks to segment end points, the bias that the model's
  discretisation and the sampling of each centreline at K picks cause, and the scatter
  between steps where it exceeds what picking noise explains (a model discrepancy). The
  naive s^2 (J^T J)^-1 is kept as ``std_plain`` for comparison only: in the 50 trials of
  ``bench/fit_coverage.py`` its 95 % interval of E covers the truth far less often.
* **Model comparison** (:mod:`magcath_ros.model.fit_comparison`): the paper's point sets
  with forces against sections with forces or rest curvature, on the same steps, by
  residual, held-out errors and BIC.

No ROS imports; SI units in the results (Pa, N, m, 1/m).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from magcath_ros.model.catheter import Catheter
from magcath_ros.model.evaluation import IMAGE_PLANE_AXES, StepErrors, step_errors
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
    residual_rms: float  # m, per residual component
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
    estimates, cov, warnings = uncertainty(problem, x, J, r)
    if problem.failures:
        warnings.append(f"{len(problem.failures)} solve(s) did not converge during the fit, e.g. {problem.failures[0]}")
    names = [s.name for s in sessions]
    modulus = next((p for p in estimates if p.name == "youngs_modulus"), None)
    fitted = FitResult(
        youngs_modulus=modulus,
        tip_forces={n: parameters.tip_force(x, k) for k, n in enumerate(names)},
        parameters=tuple(estimates),
        covariance=cov,
        residual_rms=float(np.sqrt(np.mean(r**2))) * RESIDUAL_UNIT,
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
