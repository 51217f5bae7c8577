"""How well the data determine a fit's parameters: covariance, 95 % intervals, warnings.

The residuals of a fit (:mod:`~magcath_ros.model.fit_problem`: each pick's offset across
the model's centreline, and the tip's difference) are not samples of one variance: a
pick's noise along the shape reaches none of them, so half of the inner rows carry no
noise, and the tip's enters twice. A noise-free measurement would still leave residuals
from the model's own discretisation, and a model that misses an effect leaves residuals
that the steps do not share. The naive covariance s^2 (J^T J)^-1, which treats every
row as an independent sample of the same variance, is too narrow and ignores any bias
(``bench/fit_coverage.py`` measures both). The interval here has three terms:

* **Picking noise.** Each picked coordinate carries independent noise of variance
  sigma^2; each pick's reaches its own residual through ``FitProblem.pick_maps``, at
  the noise-free picks of the fitted shapes (``FitProblem.noise_free_picks``). Seeded
  draws of picking errors of sigma go through those maps (:func:`~magcath_ros.model.fit_problem.picking_draws`);
  the least-squares estimate moves by G J^T r with G = (J^T J)^-1, and Cov_noise is the
  mean of its outer product over the draws, which the scatter test below reuses as its
  null. sigma solves E|r|^2 = |r|^2 for the noise plus the systematic residuals below,
  projected off J's columns as the fit's residuals are (:func:`noise_sigma`). While the
  fit matched picks to the end points by chord length, every pick's error slid the whole
  shape's matched points, and that matching had to be drawn exactly, not linearised
  (``bench/fit_alarm_diagnosis.py``).
* **Discretisation.** The residuals r_sys that a noise-free measurement of the converged
  shapes would leave (``FitProblem.systematic_residuals``: the shapes solved twice as
  finely, picked at the measured points' arc fractions, measured like the data and
  extrapolated) shift the fit by b = -G J^T r_sys. The estimate is the fit corrected by
  -b, the converged model's parameters, and the part of b that the extrapolation added,
  b / 2^p for a scheme of order p, is the correction's own uncertainty: (b / 2^p)^2 is
  added. Adding b b^T to an uncorrected fit instead made intervals that held the truth in
  up to 99 % of trials where the bias is as large as the noise. Where the data show no
  noise beyond what the discretisation leaves (sigma 0: data from this very model, at
  these segments), there is no finer truth to correct for: the estimate is the fit, and
  b b^T is added; so too where a finer solve did not converge (the fit warns of it).
* **Model discrepancy.** A cluster-robust (sandwich) covariance with one cluster per step
  measures how much the steps scatter about each parameter. The ratio of its standard
  deviation to the picking noise's is compared, for every determined parameter at once,
  with its distribution without a discrepancy (the same draws of picking noise, plus
  the systematic residuals r_sys, projected off J's columns as the fit's residuals are,
  each scaled by its own sigma estimate as the data's, seeded from the data:
  :func:`data_seed`): each parameter's threshold is the same order statistic of its own
  null draws, by the exact Monte Carlo rule (:func:`family_thresholds`), so that data
  that noise and r_sys alone make push some parameter over its threshold in at most
  :data:`FAMILY_FALSE_ALARM` of fits (family-wise, not per parameter). A parameter over it
  is flagged: the model misses something the data show; its noise term is stretched to
  the scatter, and a warning says so.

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

import hashlib
from dataclasses import dataclass

import numpy as np
from scipy import special

from magcath_ros.model.fit_problem import FitProblem, picking_draws

_RANK_TOLERANCE = 1e-7  # scaled singular values below this times the largest: not determined
_NULL_DRAWS = 1000  # draws of picking noise through the residuals: its covariance, the tests' null
#: The share of fits on data the model describes in which the scatter test flags some parameter.
FAMILY_FALSE_ALARM = 0.05
_NULL_SEED = 13  # with the data's own seed (data_seed): the same data always give the same intervals


@dataclass(frozen=True)
class Parameter:
    """A fitted parameter (SI) with its standard deviation and 95 % interval.

    ``std`` is what the interval uses (module docstring); ``std_noise`` (picking noise),
    ``bias`` (discretisation: ``value`` is the fit corrected by it, unless no picking noise
    was seen) and ``std_robust`` (the scatter between steps) are its parts; ``std_plain``
    is the naive s^2 (J^T J)^-1, for comparison.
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

    interval: np.ndarray  # Cov_noise (stretched where discrepant) + the discretisation's part
    centre: np.ndarray  # the estimate: the fit corrected by -b, or the fit where no noise is seen
    noise: np.ndarray
    bias: np.ndarray  # b
    plain: np.ndarray
    robust: np.ndarray
    sigma: float  # mm, picking noise per coordinate
    undetermined: np.ndarray  # (n,) bool: in the null space of J
    dof: int
    threshold: np.ndarray  # (n,) robust / noise std over which the scatter test flags a parameter
    discrepant: np.ndarray  # (n,) bool: its interval uses the scatter between steps


def covariances(problem: FitProblem, x: np.ndarray, J: np.ndarray, r: np.ndarray, warnings: list[str]) -> Covariances:
    """All estimates at the optimum ``x`` (module docstring); appends rank warnings."""
    names = problem.parameters.names
    m, n = J.shape
    G, undetermined = normal_inverse(J, names, warnings)
    plain = float(r @ r) / max(m - n, 1) * G
    rows = problem.step_rows()
    meat = np.zeros((n, n))
    for sl in rows:
        g = J[sl].T @ r[sl]
        meat += np.outer(g, g)
    robust = G @ meat @ G * (len(rows) / max(len(rows) - n, 1))
    # Picking noise through the residuals, at the noise-free picks of the fitted shapes.
    failures = len(problem.failures)
    clean = problem.noise_free_picks(x)
    finer_solved = len(problem.failures) == failures  # else the bias is not known well enough to correct by
    systematic = problem.systematic_residuals(x, clean)
    rss = float(r @ r)
    maps = problem.pick_maps(clean)
    sigma = noise_sigma(maps, J, G, rows, rss, systematic)
    rng = np.random.default_rng([_NULL_SEED, data_seed(problem)])
    unit = picking_draws(maps, [rng.standard_normal((_NULL_DRAWS, *c.shape)) for c in clean])
    moves = G @ (J.T @ unit)  # the estimate moves by -sigma moves
    unit_noise = moves @ moves.T / unit.shape[1]
    # r = d - f(x): data d = f(x) + r_sys move the estimate by -(J^T J)^-1 J^T r_sys.
    bias = -G @ J.T @ systematic
    dof = max(problem.observation_count() - n, 1)
    tested = ~undetermined if sigma > 0.0 else np.zeros(n, dtype=bool)
    threshold, ratio = np.full(n, np.inf), np.ones(n)
    if np.any(tested):
        threshold, ratio = _discrepancy(problem, x, J, G, r, unit, unit_noise, systematic, sigma, tested, warnings)
    discrepant = tested & (ratio > threshold)
    stretch = np.where(discrepant, ratio, 1.0)
    noise = sigma**2 * unit_noise
    if sigma > 0.0 and finer_solved:  # data with noise beyond the discretisation: a finer truth, corrected for
        centre, unresolved = x - bias, bias / problem.refinement_gain
    else:  # data within this model's own discretisation: no finer truth is seen
        centre, unresolved = x, bias
    interval = noise * np.outer(stretch, stretch) + np.outer(unresolved, unresolved)
    return Covariances(interval, centre, noise, bias, plain, robust, sigma, undetermined, dof, threshold, discrepant)


def _discrepancy(
    problem: FitProblem,
    x: np.ndarray,
    J: np.ndarray,
    G: np.ndarray,
    r: np.ndarray,
    unit: np.ndarray,
    unit_noise: np.ndarray,
    systematic: np.ndarray,
    sigma: float,
    tested: np.ndarray,
    warnings: list[str],
) -> tuple[np.ndarray, np.ndarray]:
    """The scatter test (module docstring, "Model discrepancy"): each parameter's threshold and
    ratio (n,); appends the sessions' warning if they disagree. ``unit`` (m, draws): picking
    noise at unit sigma through the residuals; ``unit_noise`` its covariance of the estimate."""
    n = J.shape[1]
    rows = problem.step_rows()
    rss = float(r @ r)
    sessions = SessionAgreement(problem, J, unit, tested)
    variances = np.diag(unit_noise)
    null = scatter_statistics(J, G, rows, null_units(J, G, sigma * unit, systematic, rss, sigma), variances, sessions)
    data = scatter_statistics(J, G, rows, r[:, None] / sigma, variances, sessions)[0]
    # One family: the scatter of each parameter and the sessions' agreement on the shared ones.
    limits = family_thresholds(null, data, np.append(tested, True) if sessions.tested else tested)
    if sessions.tested and data[n] > limits[n]:
        warnings.append(sessions.warning(x, r))
    return limits[:n], data[:n]


def data_seed(problem: FitProblem) -> int:
    """A seed for the null's draws from the measured points themselves: the same data always
    get the same draws, and different data independent ones, so that over many data sets
    the false-alarm rate is the test's, not that of one set of draws shared by all."""
    digest = hashlib.sha256()
    for o in problem.observations():
        digest.update(np.ascontiguousarray(o.measured, dtype=np.float64).tobytes())
    return int.from_bytes(digest.digest()[:8], "little")


def normal_inverse(J: np.ndarray, names: list[str], warnings: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(J^T J)^-1 on the subspace the data determine, and the (n,) bool of parameters in J's
    null space; appends a warning for each such direction."""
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
    return G, undetermined


def family_thresholds(
    null: np.ndarray, data: np.ndarray, tested: np.ndarray, alarm: float = FAMILY_FALSE_ALARM
) -> np.ndarray:
    """(n,) thresholds on the statistics of the ``tested`` parameters, from their ``null``
    draws (draws, n) and the ``data``'s statistics (n,): the data exceed some tested
    threshold with probability at most ``alarm`` when they are one more draw of the null,
    however many draws there are (untested: inf).

    The exact Monte Carlo test: the data are ranked with the draws, not against quantiles
    estimated from the draws. Among the D + 1 together, each one's count of the others at
    least as large in a statistic, e_j, and its smallest over the tested ones, m; the
    largest c with at most floor(alarm (D + 1)) of them having m < c. The data exceed
    statistic j's threshold, the c-th largest of its draws, when their e_j < c. Since c
    treats the data and the draws alike, a data set that is one more draw is among the
    at most floor(alarm (D + 1)) with probability at most ``alarm``. Quantiles of the draws
    alone, at the level at which a share ``alarm`` of the draws exceeds one, fire more often
    than ``alarm`` on fresh data, the more so the fewer the draws
    (``tests/test_fit_coverage.py::test_family_thresholds_hold_the_family_wise_rate``).
    """
    out = np.full(null.shape[1], np.inf)
    if not np.any(tested):
        return out
    pool = np.vstack([np.asarray(data, dtype=float)[None, tested], null[:, tested]])
    exceeding = np.argsort(np.argsort(-pool, axis=0, kind="stable"), axis=0)  # others at least as large
    smallest = exceeding.min(axis=1)
    allowed = int(np.floor(alarm * len(pool)))
    below = np.cumsum(np.bincount(smallest, minlength=len(pool) + 1))  # below[c - 1]: how many have m < c
    c = int(np.searchsorted(below, allowed, side="right"))
    if c >= 1:
        out[tested] = -np.sort(-null[:, tested], axis=0)[c - 1]
    return out


def noise_sigma(
    maps: list[np.ndarray], J: np.ndarray, G: np.ndarray, rows: list[slice], rss: float, systematic: np.ndarray
) -> float:
    """The picking noise (mm) that the fit's residuals show: sigma^2 = (|r|^2 - |P r_sys|^2) /
    tr(P A A^T), P the projection off J's columns, A the residuals' ``maps``
    (:meth:`FitProblem.pick_maps`); its expectation holds |r|^2 for data that are noise
    and r_sys. 0 where the residuals are within what the discretisation alone leaves (data
    from this very model): then no noise is seen, and no scatter is tested."""
    spread, trace = np.zeros((J.shape[1],) * 2), 0.0
    for sl, A in zip(rows, maps, strict=True):
        AJ = A.T @ J[sl]
        spread += AJ.T @ AJ
        trace += float(np.sum(A * A))
    left = rss - float(np.sum(_project_off(J, G, systematic[:, None]) ** 2))
    return float(np.sqrt(max(left, 0.0) / max(trace - float(np.trace(G @ spread)), 1e-300)))


def _project_off(J: np.ndarray, G: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Residuals ``R`` (m, draws) without their part along J's columns, as a fit leaves them."""
    return R - J @ (G @ (J.T @ R))


def null_units(
    J: np.ndarray, G: np.ndarray, R: np.ndarray, systematic: np.ndarray, rss: float, sigma: float
) -> np.ndarray:
    """The scatter test's null residuals (m, draws): picking noise ``R`` (mm) plus the
    systematic residuals, projected off J as the fit's residuals are, each draw scaled to the
    data's |r|^2 = ``rss`` (its own noise estimate, as the data's), in units of the data's
    ``sigma`` (mm)."""
    residuals = _project_off(J, G, R + systematic[:, None])
    return residuals * (np.sqrt(rss / np.maximum(np.sum(residuals**2, axis=0), 1e-300)) / sigma)


def scatter_statistics(
    J: np.ndarray, G: np.ndarray, rows: list[slice], R: np.ndarray, unit_noise: np.ndarray, sessions: SessionAgreement
) -> np.ndarray:
    """(draws, n [+ 1]): the scatter test's statistics for residuals ``R`` (m, draws) in units
    of the picking noise: each parameter's ratio (:func:`_ratios`), then the sessions'
    agreement if it is tested."""
    ratios = _ratios(J, G, rows, R, unit_noise)
    return np.column_stack([ratios, sessions.statistic(R)]) if sessions.tested else ratios


def _ratios(J: np.ndarray, G: np.ndarray, rows: list[slice], R: np.ndarray, unit_noise: np.ndarray) -> np.ndarray:
    """(draws, n): each parameter's robust std (the scatter between steps) over its noise std
    (``unit_noise``: its variance at unit picking noise), for residuals ``R`` (m, draws)."""
    n = J.shape[1]
    robust = np.zeros((n, R.shape[1]))
    for sl in rows:
        robust += (G @ (J[sl].T @ R[sl])) ** 2
    robust *= len(rows) / max(len(rows) - n, 1)
    return np.sqrt(robust / np.maximum(unit_noise, 1e-300)[:, None]).T


class SessionAgreement:
    """Do the sessions agree about the shared parameters (E, the section factors)?

    Each session alone, linearised at the joint fit, would move its parameters (the shared
    ones and its own) by d_k = -(J_k^T J_k)^-1 J_k^T r_k; with picking noise alone the shared
    part s_k of d_k has the covariance V_k (through the residuals, as ``Cov_noise``). The
    statistic is sum_k s_k^T V_k^-1 s_k, in units of the picking noise; its distribution
    without a discrepancy comes from the same seeded draws as the scatter test's. A
    modulus that differs between sessions shows here more than in the scatter between
    steps, since each session's own tip force takes up part of it step by step.
    """

    def __init__(self, problem: FitProblem, J: np.ndarray, noise: np.ndarray, determined: np.ndarray) -> None:
        """``noise`` (m, draws): draws of picking noise at unit sigma through the residuals."""
        specs = problem.parameters.specs
        self.names = problem.parameters.names
        self.shared = [j for j, spec in enumerate(specs) if spec.session is None and determined[j]]
        self.parts = []  # per session: (rows, columns, J_k^+, positions of the shared in columns, V_ss^-1)
        step_rows, first = problem.step_rows(), 0
        for k, session in enumerate(problem.sessions):
            count = len(problem.steps[session.name])
            steps = range(first, first + count)
            first += count
            if not self.shared or count == 0:
                continue
            rows = np.concatenate([np.arange(step_rows[i].start, step_rows[i].stop) for i in steps])
            columns = problem.parameters.columns(k)
            Jk = J[np.ix_(rows, columns)]
            H = np.linalg.pinv(Jk.T @ Jk, rcond=1e-12)
            where = [columns.index(j) for j in self.shared]
            moves = (H @ Jk.T @ noise[rows])[where]
            V = moves @ moves.T / noise.shape[1]
            self.parts.append((rows, columns, H @ Jk.T, where, np.linalg.pinv(V, rcond=1e-12)))
        self.specs = specs

    @property
    def tested(self) -> bool:
        return len(self.parts) >= 2

    def statistic(self, R: np.ndarray) -> np.ndarray:
        """(draws,) the statistic for residuals ``R`` (m, draws) in units of the picking noise."""
        total = np.zeros(R.shape[1])
        for rows, _, D, where, W in self.parts:
            s = (D @ R[rows])[where]
            total += np.einsum("id,ij,jd->d", s, W, s)
        return total

    def warning(self, x: np.ndarray, r: np.ndarray) -> str:
        """The warning for the fit's residuals ``r`` (mm) at ``x``: each session's own values."""
        each = []
        for j in self.shared:
            spec = self.specs[j]
            values = [
                spec.value(x[j] - (D @ r[rows])[where[self.shared.index(j)]]) for rows, _, D, where, _ in self.parts
            ]
            unit = f" {spec.unit}" if spec.unit else ""
            each.append(f"{spec.name} {', '.join(f'{v * spec.display:.4g}' for v in values)}{unit}")
        return (
            f"the sessions disagree about the shared parameters more than picking noise explains (each session "
            f"alone would give {'; '.join(each)}; picking noise and discretisation alone make this test or the "
            f"scatter test fire in {FAMILY_FALSE_ALARM:.0%} of fits): the parameter differs between the sessions, "
            "or the model misses an effect that differs between them; the shared interval does not cover that"
        )


def uncertainty(
    problem: FitProblem, x: np.ndarray, J: np.ndarray, r: np.ndarray
) -> tuple[list[Parameter], np.ndarray, list[str], np.ndarray]:
    """The parameters with their intervals, the covariance (SI), the warnings, and the
    estimate in the optimiser's units (the fit ``x`` corrected for its discretisation)."""
    warnings: list[str] = []
    c = covariances(problem, x, J, r, warnings)
    x = np.clip(c.centre, *problem.parameters.bounds)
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
                f"{noise * spec.display:.2g} from picking noise, a ratio over {c.threshold[j]:.2f}, which picking "
                f"noise and discretisation alone make some parameter of the fit exceed in {FAMILY_FALSE_ALARM:.0%} "
                "of fits): the "
                "model misses an effect the data show, or the parameter acts nonlinearly; its interval uses the "
                "scatter between steps"
            )
        half = t * np.sqrt(variance[j]) if finite[j] else np.inf
        low = max(spec.value(x[j] - half) if np.isfinite(half) else -np.inf, lo)
        high = min(spec.value(x[j] + half) if np.isfinite(half) else np.inf, hi)
        params.append(
            Parameter(spec.name, value, std, float(low), float(high), ok, si_std(c.plain, j), robust, spec.unit,
                      spec.display, noise, float(c.bias[j] * slope[j]))
        )  # fmt: skip
    return params, cov, warnings, x
