"""How well the data determine a fit's parameters: covariance, 95 % intervals, warnings.

The residuals of a fit are not independent samples: a step's N matched points are
interpolated from its K picked points (two neighbours share each pick), a noise-free
measurement would still leave residuals from sampling the centreline at K points and
from the model's own discretisation, and a model that misses an effect leaves residuals
that the steps do not share. The naive covariance s^2 (J^T J)^-1, which treats every
residual as an independent sample, is too narrow (its 95 % interval of E covered the
truth in 84 % of the 50 trials of ``bench/fit_coverage.py``) and ignores any bias. The
interval here has three terms:

* **Picking noise.** Each picked coordinate carries independent noise of variance
  sigma^2. It reaches the residuals through the matching (``FitProblem.pick_maps``:
  r = A e), so Cov(r) = sigma^2 A A^T step by step, and the least-squares estimate moves
  by -G J^T r with G = (J^T J)^-1: Cov_noise = sigma^2 G (J^T A A^T J) G. sigma^2 is
  estimated from the residuals, unbiased under this model:
  |r|^2 / (tr(A A^T) - tr(G J^T A A^T J)).
* **Discretisation.** The residuals r_sys that a noise-free measurement of the fitted
  shapes would leave (``FitProblem.systematic_residuals``: the shapes solved twice as
  finely, picked at the measured points' arc fractions and matched like the data) shift
  the estimate by b = -G J^T r_sys; b b^T is added, so each interval reaches at least
  about twice that bias.
* **Model discrepancy.** A cluster-robust (sandwich) covariance with one cluster per step
  measures how much the steps scatter about each parameter. Where at least 10 steps
  inform a parameter and that scatter exceeds what picking noise explains by more than
  half (in standard deviation), the model misses something the data show: the
  parameter's noise term is stretched to the scatter, and a warning says so. With fewer
  steps (a session's own parameters) the scatter is too uncertain to use: a warning
  only, above twice the noise.

The reported standard deviation is the square root of the diagonal of the sum; the 95 %
interval is u +- t std in the optimiser's variable u (the logarithm of the modulus and
of a stiffness factor, so their intervals are asymmetric), t Student's with (measured
coordinates - parameters) degrees of freedom, clipped to the parameter's bounds. Other
warnings name a parameter the data do not determine: a rank-deficient Jacobian, a
standard deviation beyond the parameter's limit
(:class:`~magcath_ros.model.fit_parameters.ParameterSpec`), a value on its bound.

No ROS imports; covariance in SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import special

from magcath_ros.model.fit_problem import FitProblem

_RANK_TOLERANCE = 1e-7  # scaled singular values below this times the largest: not determined
_NULL_DRAWS = 200  # draws of picking noise alone, for the discrepancy test
_NULL_SEED = 13  # fixed: the same data always give the same intervals


@dataclass(frozen=True)
class Parameter:
    """A fitted parameter (SI) with its standard deviation and 95 % interval.

    ``std`` is what the interval uses (module docstring); ``std_noise`` (picking noise),
    ``bias`` (discretisation) and ``std_robust`` (the scatter between steps) are its
    parts; ``std_plain`` is the naive s^2 (J^T J)^-1, for comparison.
    ``unit``/``display``: the value times ``display`` is in ``unit``.
    """

    name: str
    value: float
    std: float
    low: float
    high: float
    identifiable: bool = True
    std_plain: float = float("nan")
    std_robust: float = float("nan")
    unit: str = ""
    display: float = 1.0
    std_noise: float = float("nan")
    bias: float = float("nan")


@dataclass(frozen=True)
class Covariances:
    """The estimates of one fit, in the optimiser's units."""

    interval: np.ndarray  # Cov_noise (stretched where discrepant) + b b^T
    noise: np.ndarray
    bias: np.ndarray  # b
    plain: np.ndarray
    robust: np.ndarray
    sigma: float  # mm, picking noise per coordinate
    undetermined: np.ndarray  # (n,) bool: in the null space of J
    dof: int
    threshold: np.ndarray  # (n,) robust / noise std that picking noise alone exceeds once in 100
    discrepant: np.ndarray  # (n,) bool: its interval uses the scatter between steps


def covariances(problem: FitProblem, x: np.ndarray, J: np.ndarray, r: np.ndarray, warnings: list[str]) -> Covariances:
    """All estimates at the optimum ``x`` (module docstring); appends rank warnings."""
    names = problem.parameters.names
    m, n = J.shape
    # The spectrum of J^T J with its columns scaled to unit norm (an n x n eigenproblem: a
    # tall SVD costs milliseconds in a threaded BLAS); sqrt of its eigenvalues are the
    # singular values of the scaled J.
    norms = np.linalg.norm(J, axis=0)
    norms = np.where(norms > 0.0, norms, 1.0)
    eig, vec = np.linalg.eigh((J.T @ J) / np.outer(norms, norms))
    sv = np.sqrt(np.maximum(eig, 0.0))
    tiny = sv <= max(sv.max(), 1e-300) * _RANK_TOLERANCE
    for i in np.flatnonzero(tiny):
        involved = [names[j] for j in np.flatnonzero(np.abs(vec[:, i]) > 0.3)]
        warnings.append(
            f"the data cannot determine {' and '.join(involved)}: the Jacobian is rank-deficient "
            f"(scaled singular value {sv[i]:.2e} of {sv.max():.2e}); the value is the starting guess, "
            "its interval is meaningless"
        )
    undetermined = np.any(tiny[None, :] & (np.abs(vec) > 0.3), axis=1)
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, eig))
    G = ((vec * inv) @ vec.T) / np.outer(norms, norms)  # (J^T J)^-1 on the determined subspace
    plain = float(r @ r) / max(m - n, 1) * G
    rows = problem.step_rows()
    meat = np.zeros((n, n))
    for sl in rows:
        g = J[sl].T @ r[sl]
        meat += np.outer(g, g)
    robust = G @ meat @ G * (len(rows) / max(len(rows) - n, 1))
    spread = np.zeros((n, n))
    trace = 0.0
    maps = problem.pick_maps()
    for sl, A in zip(rows, maps, strict=True):
        AJ = A.T @ J[sl]
        spread += AJ.T @ AJ
        trace += float(np.sum(A * A))
    sigma2 = float(r @ r) / max(trace - float(np.trace(G @ spread)), 1e-300)
    noise = sigma2 * G @ spread @ G
    # r = d - f(x): data d = f(x) + r_sys move the estimate by -(J^T J)^-1 J^T r_sys.
    bias = -G @ J.T @ problem.systematic_residuals(x)
    dof = max(problem.observation_count() - n, 1)
    # Model discrepancy: where the steps scatter about a parameter more than picking noise
    # alone would make them once in 100, the scatter between steps sets its interval.
    ratio = np.sqrt(np.maximum(np.diag(robust), 0.0) / np.maximum(np.diag(noise), 1e-300))
    threshold = np.percentile(_null_ratios(J, G, rows, maps, np.diag(noise) / sigma2), 99.0, axis=0)
    discrepant = ratio > threshold
    stretch = np.where(discrepant, ratio, 1.0)
    interval = noise * np.outer(stretch, stretch) + np.outer(bias, bias)
    return Covariances(
        interval, noise, bias, plain, robust, float(np.sqrt(sigma2)), undetermined, dof, threshold, discrepant
    )


def _null_ratios(
    J: np.ndarray, G: np.ndarray, rows: list[slice], maps: list[np.ndarray], unit_noise: np.ndarray
) -> np.ndarray:
    """(draws, n): the ratio robust std / noise std of each parameter when the residuals are
    picking noise alone (unit variance, through the matching, projected off J's columns),
    from seeded draws: the ratio's distribution without a model discrepancy."""
    rng = np.random.default_rng(_NULL_SEED)
    noise = [A @ rng.standard_normal((A.shape[1], _NULL_DRAWS)) for A in maps]
    R = np.vstack(noise)
    R -= J @ (G @ (J.T @ R))
    n = J.shape[1]
    robust = np.zeros((n, _NULL_DRAWS))
    for sl in rows:
        robust += (G @ (J[sl].T @ R[sl])) ** 2
    robust *= len(rows) / max(len(rows) - n, 1)
    return np.sqrt(robust / np.maximum(unit_noise, 1e-300)[:, None]).T


def uncertainty(
    problem: FitProblem, x: np.ndarray, J: np.ndarray, r: np.ndarray
) -> tuple[list[Parameter], np.ndarray, list[str]]:
    """The parameters with their intervals, the covariance (SI) and the warnings."""
    warnings: list[str] = []
    c = covariances(problem, x, J, r, warnings)
    specs = problem.parameters.specs
    slope = problem.parameters.derivatives(x)  # d(SI value)/du
    t = float(special.stdtrit(c.dof, 0.975))  # Student's t quantile (scipy.stats takes 0.5 s to import)
    variance = np.where(c.undetermined, np.inf, np.diag(c.interval))
    finite = np.isfinite(variance)
    cov = np.where(np.outer(finite, finite), c.interval, np.inf) * np.outer(slope, slope)

    def si_std(matrix: np.ndarray, j: int) -> float:
        return float(np.sqrt(max(matrix[j, j], 0.0)) * abs(slope[j])) if finite[j] else float("inf")

    params: list[Parameter] = []
    for j, spec in enumerate(specs):
        value = spec.value(x[j])
        std, robust = si_std(c.interval, j), si_std(c.robust, j)
        ok = bool(finite[j])
        unit = f" {spec.unit}" if spec.unit else ""
        shown = f"{value * spec.display:.4g} +- {std * spec.display:.2g}{unit}"
        limit = spec.std_limit * (abs(value) if spec.relative else 1.0)
        if ok and std > limit:
            ok = False
            bound = f"{spec.std_limit:.0%}" if spec.relative else f"{spec.std_limit * spec.display:g}{unit}"
            warnings.append(
                f"the data hardly determine {spec.name}: {shown} (more than {bound}): the shapes barely "
                "depend on it, or it trades off against another parameter; use more or larger steps"
            )
        lo, hi = spec.bounds
        if np.isfinite(lo) and min(value / lo, hi / value) <= 1.0 + 1e-6:
            ok = False
            warnings.append(
                f"{spec.name} sits on its bound {value * spec.display:.4g}{unit} (allowed "
                f"{lo * spec.display:g}-{hi * spec.display:g}): the data ask for a value outside it; "
                "its interval is not meaningful"
            )
        noise = si_std(c.noise, j)
        if c.discrepant[j]:
            warnings.append(
                f"the steps disagree about {spec.name} more than picking noise explains (+- "
                f"{robust * spec.display:.2g}{unit} from the scatter between steps, +- "
                f"{noise * spec.display:.2g} from picking noise; noise alone exceeds a ratio of "
                f"{c.threshold[j]:.2f} once in 100): the model misses an effect the data show, or the parameter "
                "acts nonlinearly; its interval uses the scatter between steps"
            )
        half = t * np.sqrt(variance[j]) if finite[j] else np.inf
        low = max(spec.value(x[j] - half) if np.isfinite(half) else -np.inf, lo)
        high = min(spec.value(x[j] + half) if np.isfinite(half) else np.inf, hi)
        params.append(
            Parameter(spec.name, value, std, float(low), float(high), ok, si_std(c.plain, j), robust, spec.unit,
                      spec.display, noise, float(c.bias[j] * slope[j]))
        )  # fmt: skip
    return params, cov, warnings
