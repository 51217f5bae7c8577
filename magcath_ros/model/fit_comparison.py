"""Comparing model variants fitted to the same sessions, so that more parameters are not
rewarded for free.

Each :class:`Variant` is a catheter description (the file's, or its coil sets made points)
and the parameter groups fitted to it (:mod:`magcath_ros.model.fit_parameters`):

* ``paper``: point coil sets, E and a virtual tip force per session (Section V-B);
* ``sections+forces``: the file's coil sections, E, their stiffness factor, a tip force
  per session;
* ``sections+rest-curvature``: the file's coil sections, E, their stiffness factor, a
  rest curvature per session.

All are fitted to the same used steps at the same N and scheme, and judged by their
residual, the errors on the used and the held-out steps (Section IV-D), and the Bayesian
information criterion of a Gaussian likelihood with one unknown variance,

    BIC = n ln(RSS / m) + k ln n,

with RSS the residual sum of squares over its m components, k the number of fitted
parameters and n the number of independent measured coordinates behind the residuals
(2 per picked point after the clamp, at most N per step: the matched points interpolate
the picks, so m overstates the data). The variant with the lowest BIC is preferred; a
difference above 10 is strong evidence. The criterion assumes independent errors on the
picks: where the model misses systematically, its RSS grows and so does its BIC.

No ROS imports.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from magcath_ros.model.catheter import Catheter
from magcath_ros.model.evaluation import ErrorSummary
from magcath_ros.model.fit_parameters import point_sets


@dataclass(frozen=True)
class Variant:
    """A catheter description (``catheter(base)``) and the groups fitted to it."""

    name: str
    description: str
    groups: tuple[str, ...]
    catheter: Callable[[Catheter], Catheter]


def _as_given(base: Catheter) -> Catheter:
    return base


VARIANTS: tuple[Variant, ...] = (
    Variant("paper", "point coil sets; E, a tip force per session", ("modulus", "forces"), point_sets),
    Variant(
        "sections+forces", "coil sections; E, stiffness factor, a tip force per session",
        ("modulus", "sections", "forces"), _as_given,
    ),
    Variant(
        "sections+rest-curvature", "coil sections; E, stiffness factor, a rest curvature per session",
        ("modulus", "sections", "rest-curvature"), _as_given,
    ),
)  # fmt: skip


@dataclass(frozen=True)
class VariantScore:
    """How one variant fared (m); ``result`` is its :class:`~magcath_ros.model.calibration.FitResult`."""

    variant: Variant
    parameters: int
    residual_rms: float
    used: ErrorSummary
    held_out: ErrorSummary | None
    bic: float
    delta_bic: float  # above the best variant's
    result: object


def information_criterion(residual_sum_of_squares: float, residuals: int, observations: int, parameters: int) -> float:
    """BIC = n ln(RSS / m) + k ln n (module docstring)."""
    n = observations
    return float(n * np.log(residual_sum_of_squares / residuals) + parameters * np.log(n))


def compare(
    base: Catheter,
    fit_variant: Callable[[Catheter, Sequence[str]], object],
    variants: Sequence[Variant] = VARIANTS,
) -> list[VariantScore]:
    """Fit each variant with ``fit_variant(catheter, groups)`` (a
    :func:`~magcath_ros.model.calibration.fit` with the sessions and options bound) and
    score it, in the order given. ``ValueError`` from a variant (e.g. sections on a
    catheter without them) propagates."""
    rows = []
    for v in variants:
        result = fit_variant(v.catheter(base), v.groups)
        used = [e for name, errs in result.errors.items() for i, e in errs.items() if i in result.used[name]]
        held = [e for name, errs in result.errors.items() for i, e in errs.items() if i in result.held_out[name]]
        bic = information_criterion(
            result.residual_sum_of_squares, result.residual_count, result.observation_count, len(result.parameters)
        )
        rows.append((v, result, used, held, bic))
    best = min(bic for *_, bic in rows)
    return [
        VariantScore(
            variant=v,
            parameters=len(result.parameters),
            residual_rms=result.residual_rms,
            used=ErrorSummary.of(used),
            held_out=ErrorSummary.of(held) if held else None,
            bic=bic,
            delta_bic=bic - best,
            result=result,
        )
        for v, result, used, held, bic in rows
    ]
