"""Estimating the material and rest-shape parameters from sessions (Section V-B).

Liu et al. estimate "a single Young's modulus ... for all cases, whereas separate
virtual external forces were estimated for each of the individual cases" (footnote 8),
from "four experimental data points selected from each case together with the
corresponding rest shapes", "by minimizing the errors between the actual deflection
and the estimated deflection, including the tip deflection errors and the shape
estimation errors, which are described in Section IV-D" (Section V-B). This module
does that with :func:`scipy.optimize.least_squares`:

* **Parameters.** Young's modulus E (one for all sessions, bounded to the maker's
  1-50 MPa) and, per session, the virtual tip force (dead load, base frame) along
  ``force_axes`` (default ``"x"``: the in-plane lateral direction; ``"xz"`` adds the
  component along the hanging catheter, which the shapes hardly determine).
* **Steps.** Per session the rest step and ``steps`` others spread evenly over the
  session (:func:`select_steps`); the rest are held out.
* **Residuals.** Per used step, the image-plane differences (x and z, in mm) between
  the measured points matched to the segment end points 1..N (Section IV-D, see
  :mod:`magcath_ros.model.evaluation`) and the model's end points: the squared
  shape errors; the tip's difference enters once more, times ``tip_weight``: the tip
  error of Section IV-D.
* **Uncertainty.** From the Jacobian J at the optimum (finite differences of
  warm-started solves): covariance s^2 (J^T J)^-1 with the residual variance
  s^2 = |r|^2 / (m - n); 95 % intervals with Student's t (the modulus's clipped to
  its bounds). Residuals of one shape are correlated (a rest-shape or stiffness
  mismatch moves all its points together), so a
  cluster-robust (sandwich) covariance that treats each step as one independent
  sample is computed as well; the reported standard deviation is the larger of the
  two. A (numerically) rank-deficient J, an interval wider than the parameter
  allows, or a modulus on its bound give a message naming the parameter.
* **Residual check.** :func:`check_residual` compares the fit's residual with the
  picking noise the measured points themselves show (:func:`measurement_noise`) and,
  when it is far above it, names the likely cause: a force axis left out, steps that
  disagree, or a model that does not describe the shapes.

No ROS imports; SI units in the results (Pa, N, m).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from magcath_ros.model.catheter import Catheter
from magcath_ros.model.evaluation import IMAGE_PLANE_AXES, StepErrors, match_measured, project, step_errors
from magcath_ros.model.solver import DeflectionModel, Solution

MODULUS_BOUNDS = (1.0e6, 50.0e6)  # Pa, the maker's range (Section V-B)
_AXES = {"x": 0, "y": 1, "z": 2}
_E_UNIT = 1.0e6  # the optimiser sees E in MPa
_F_UNIT = 1.0e-3  # and forces in mN
_RESIDUAL_UNIT = 1.0e-3  # residuals in mm
_FD_E = 1.0e-6  # relative finite-difference step of E
_FD_F = 1.0e-6  # mN, finite-difference step of a force
# Reported as not determined by the data: relative std of E above this, ...
_E_REL_STD_LIMIT = 0.25
# ... a force component's std above this (N; 0.25 mN moves the free tip ~4 mm).
_F_STD_LIMIT = 0.25e-3


@dataclass(frozen=True)
class Observation:
    """One step of a session: inputs (model coil order) and the measured points."""

    index: int
    currents: np.ndarray  # (n_coils,) A
    field: np.ndarray  # (3,) T, base frame
    measured: np.ndarray  # (K, 3) m, base frame, clamp to tip
    is_rest: bool = False


@dataclass(frozen=True)
class SessionData:
    """The steps of one session, in time order."""

    name: str
    steps: tuple[Observation, ...]


@dataclass(frozen=True)
class Parameter:
    """A fitted parameter (SI) with its standard deviation and 95 % interval."""

    name: str
    value: float
    std: float
    low: float
    high: float
    identifiable: bool = True
    std_plain: float = float("nan")  # from s^2 (J^T J)^-1 alone
    std_robust: float = float("nan")  # from the per-step sandwich alone


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit` found. ``errors[session][index]`` are the Section IV-D errors of
    every step at the fitted parameters; ``used``/``held_out`` the step indices."""

    youngs_modulus: Parameter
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

    def catheter(self, base: Catheter, session: str | None = None) -> Catheter:
        """``base`` with the fitted modulus, and ``session``'s tip force if named."""
        force = tuple(self.tip_forces[session].tolist()) if session is not None else base.tip_force
        return with_parameters(base, self.youngs_modulus.value, force)


def with_parameters(base: Catheter, youngs_modulus: float, tip_force: Sequence[float]) -> Catheter:
    """``base`` with another modulus (Pa) and tip force (N, base frame)."""
    tube = dataclasses.replace(base.tube, youngs_modulus=float(youngs_modulus))
    fx, fy, fz = (float(v) for v in tip_force)
    return dataclasses.replace(base, tube=tube, tip_force=(fx, fy, fz))


def select_steps(steps: Sequence[Observation], count: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(used, held out) step indices: the first rest step plus ``count`` others evenly spread.

    ``ValueError`` if the session has no rest step (the rest shape fixes its tip force).
    """
    if count < 0:
        raise ValueError(f"--steps must not be negative, got {count}")
    rest = next((s.index for s in steps if s.is_rest), None)
    if rest is None:
        raise ValueError("no rest step (all currents zero): the session's rest force cannot be fitted")
    others = [s.index for s in steps if s.index != rest]
    if count >= len(others):
        chosen = others
    elif count == 1:
        chosen = others[-1:]  # the largest excitation
    else:
        picks = np.unique(np.round(np.linspace(0, len(others) - 1, count)).astype(int))
        chosen = [others[i] for i in picks]
    used = tuple(sorted([rest, *chosen]))
    held = tuple(s.index for s in steps if s.index not in used)
    return used, held


def predict(
    model: DeflectionModel, steps: Sequence[Observation], initial: Sequence[Solution | None] | None = None
) -> list[Solution]:
    """Solve each step, warm-started from ``initial[i]`` if given, else from the step before.

    Steps are taken in order, as the currents were ramped in the session (Section V-A),
    so each solve stays on the branch the catheter followed.
    """
    out: list[Solution] = []
    last: Solution | None = None
    for i, step in enumerate(steps):
        start = initial[i] if initial is not None and initial[i] is not None else last
        sol = model.solve(step.currents, step.field, initial=start, enforce_limits=False)
        if not sol.converged and start is not None:
            sol = model.solve(step.currents, step.field, enforce_limits=False)
        out.append(sol)
        if sol.converged:
            last = sol
    return out


class _Problem:
    """The least-squares problem: parameter vector <-> catheters, residuals, Jacobian."""

    def __init__(
        self,
        base: Catheter,
        sessions: Sequence[SessionData],
        used: dict[str, tuple[int, ...]],
        segments: int,
        scheme: str,
        axes: tuple[int, ...],
        tip_weight: float,
        plane_axes: Sequence[int],
        progress: Callable[[str], None] | None,
    ) -> None:
        self.base, self.segments, self.scheme = base, segments, scheme
        self.axes, self.tip_weight, self.plane_axes = axes, tip_weight, tuple(plane_axes)
        self.progress = progress
        self.sessions = list(sessions)
        self.steps = {s.name: [o for o in s.steps if o.index in used[s.name]] for s in sessions}
        arcs = DeflectionModel(base, segments, scheme).arc_lengths
        self.matched = {
            name: [match_measured(o.measured, arcs, plane_axes) for o in obs] for name, obs in self.steps.items()
        }
        self.cache: dict[str, list[Solution | None]] = {n: [None] * len(o) for n, o in self.steps.items()}
        self.evaluations = 0
        self.failures: list[str] = []
        self.n_force = len(axes)

    def names(self) -> list[str]:
        out = ["youngs_modulus"]
        for s in self.sessions:
            out += [f"tip_force_{'xyz'[a]}[{s.name}]" for a in self.axes]
        return out

    def force(self, x: np.ndarray, k: int) -> np.ndarray:
        f = np.zeros(3)
        f[list(self.axes)] = x[1 + k * self.n_force : 1 + (k + 1) * self.n_force] * _F_UNIT
        return f

    def session_residuals(self, x: np.ndarray, k: int, keep: bool) -> np.ndarray:
        """Residuals (mm) of session k at parameters x (E in MPa, forces in mN)."""
        s = self.sessions[k]
        model = DeflectionModel(
            with_parameters(self.base, x[0] * _E_UNIT, self.force(x, k)), self.segments, self.scheme
        )
        sols = predict(model, self.steps[s.name], self.cache[s.name])
        parts = []
        for sol, matched, obs in zip(sols, self.matched[s.name], self.steps[s.name], strict=True):
            if not sol.converged:
                self.failures.append(f"{s.name} step {obs.index}: {sol.message}")
            diff = (matched - project(sol.positions, self.plane_axes))[1:] / _RESIDUAL_UNIT
            parts += [diff.reshape(-1), self.tip_weight * diff[-1]]
        if keep:
            self.cache[s.name] = [sol if sol.converged else None for sol in sols]
        return np.concatenate(parts)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        r = np.concatenate([self.session_residuals(x, k, True) for k in range(len(self.sessions))])
        if self.progress is not None:
            self.progress(
                f"evaluation {self.evaluations}: E = {x[0]:.4f} MPa, RMS residual {np.sqrt(np.mean(r**2)):.4f} mm"
            )
        return r

    def blocks(self, x: np.ndarray) -> list[tuple[slice, np.ndarray]]:
        """Per session: (its rows, its residuals at x) with the cached warm starts."""
        out, row = [], 0
        for k in range(len(self.sessions)):
            r = self.session_residuals(x, k, True)
            out.append((slice(row, row + len(r)), r))
            row += len(r)
        return out

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Forward differences; a session's rows depend on E and its own forces only."""
        base = self.blocks(x)
        m = base[-1][0].stop
        J = np.zeros((m, len(x)))
        h_e = _FD_E * x[0]
        for k, (rows, r0) in enumerate(base):
            xe = x.copy()
            xe[0] += h_e
            J[rows, 0] = (self.session_residuals(xe, k, False) - r0) / h_e
            for j in range(self.n_force):
                col = 1 + k * self.n_force + j
                xf = x.copy()
                xf[col] += _FD_F
                J[rows, col] = (self.session_residuals(xf, k, False) - r0) / _FD_F
        return J

    def step_rows(self) -> list[slice]:
        """The residual rows of each used step (the clusters of the robust covariance)."""
        out, row = [], 0
        per_step = len(self.plane_axes) * (self.segments + 1)  # N end points and the tip once more
        for s in self.sessions:
            for _ in self.steps[s.name]:
                out.append(slice(row, row + per_step))
                row += per_step
        return out


def fit(
    base: Catheter,
    sessions: Sequence[SessionData],
    *,
    steps: int = 4,
    segments: int = 27,
    scheme: str = "midpoint",
    force_axes: str = "x",
    tip_weight: float = 1.0,
    initial_modulus: float | None = None,
    plane_axes: Sequence[int] = IMAGE_PLANE_AXES,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit one Young's modulus and one virtual tip force per session (Section V-B).

    See the module docstring. ``initial_modulus`` (Pa) defaults to the catheter's,
    clipped into the bounds. Raises ``ValueError`` for no sessions, a session without a
    rest step, bad ``force_axes``.
    """
    if not sessions:
        raise ValueError("no sessions to fit")
    if not force_axes or any(a not in _AXES for a in force_axes) or len(set(force_axes)) != len(force_axes):
        raise ValueError(f"force_axes must be letters of 'xyz' without repeats, got {force_axes!r}")
    axes = tuple(_AXES[a] for a in force_axes)
    used, held = {}, {}
    for s in sessions:
        try:
            used[s.name], held[s.name] = select_steps(s.steps, steps)
        except ValueError as exc:
            raise ValueError(f"session {s.name}: {exc}") from None
    problem = _Problem(base, sessions, used, segments, scheme, axes, tip_weight, plane_axes, progress)
    e0 = base.tube.youngs_modulus if initial_modulus is None else initial_modulus
    lo, hi = MODULUS_BOUNDS[0] / _E_UNIT, MODULUS_BOUNDS[1] / _E_UNIT
    x0 = np.concatenate([[np.clip(e0 / _E_UNIT, lo * 1.001, hi * 0.999)], np.zeros(len(sessions) * len(axes))])
    x0 = _initial_forces(problem, x0)
    n = len(x0)
    lower = np.full(n, -np.inf)
    upper = np.full(n, np.inf)
    lower[0], upper[0] = lo, hi
    result = optimize.least_squares(
        problem.residuals, x0, jac=lambda x: problem.jacobian(x), bounds=(lower, upper), x_scale="jac",
        xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=100,
    )  # fmt: skip
    x = result.x
    J = problem.jacobian(x)
    r = np.concatenate([rr for _, rr in problem.blocks(x)])
    parameters, cov, warnings = _uncertainty(problem, x, J, r, (lo, hi))
    if problem.failures:
        warnings.append(f"{len(problem.failures)} solve(s) did not converge during the fit, e.g. {problem.failures[0]}")
    tip_forces = {s.name: problem.force(x, k) for k, s in enumerate(sessions)}
    fitted = FitResult(
        youngs_modulus=parameters[0],
        tip_forces=tip_forces,
        parameters=tuple(parameters),
        covariance=cov,
        residual_rms=float(np.sqrt(np.mean(r**2))) * _RESIDUAL_UNIT,
        cost=float(result.cost),
        evaluations=problem.evaluations,
        success=bool(result.success),
        message=str(result.message),
        warnings=tuple(warnings),
        used=used,
        held_out=held,
    )
    errors, solutions = evaluate_all(fitted, base, sessions, segments, scheme, plane_axes)
    return dataclasses.replace(fitted, errors=errors, solutions=solutions)


def _initial_forces(problem: _Problem, x0: np.ndarray) -> np.ndarray:
    """Start each session's lateral force from the linear cantilever estimate of its rest tip.

    A tip force F on a weightless cantilever moves the tip by F L^3 / (3 E I); the
    hanging catheter's weight stiffens it, so this is a rough but safe start.
    """
    x = x0.copy()
    length = problem.base.tube.length
    ei = x[0] * _E_UNIT * problem.base.tube.second_moment
    for k, s in enumerate(problem.sessions):
        rest = next(o for o in problem.steps[s.name] if o.is_rest)
        tip = rest.measured[-1]
        for j, a in enumerate(problem.axes):
            if a != 2:
                x[1 + k * problem.n_force + j] = 3.0 * ei * tip[a] / length**3 / _F_UNIT
    return x


def _uncertainty(
    problem: _Problem, x: np.ndarray, J: np.ndarray, r: np.ndarray, bounds: tuple[float, float]
) -> tuple[list[Parameter], np.ndarray, list[str]]:
    """Covariance at the optimum, intervals and identifiability messages (SI units)."""
    names = problem.names()
    m, n = J.shape
    dof = max(m - n, 1)
    s2 = float(r @ r) / dof
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    warnings: list[str] = []
    tiny = sv <= max(sv[0], 1e-300) * 1e-8
    for i in np.flatnonzero(tiny):
        involved = [names[j] for j in np.flatnonzero(np.abs(vt[i]) > 0.3)]
        warnings.append(
            f"the data cannot determine {' and '.join(involved)}: the Jacobian is rank-deficient "
            f"(singular value {sv[i]:.2e} of {sv[0]:.2e}); the value is the starting guess, "
            "its interval is meaningless"
        )
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, sv) ** 2)
    jtj_inv = (vt.T * inv) @ vt
    cov_plain = s2 * jtj_inv
    # Cluster-robust (sandwich) covariance, one cluster per used step.
    meat = np.zeros((n, n))
    rows = problem.step_rows()
    for sl in rows:
        g = J[sl].T @ r[sl]
        meat += np.outer(g, g)
    c = len(rows)
    cov_robust = jtj_inv @ meat @ jtj_inv * (c / max(c - n, 1))
    variance = np.maximum(np.diag(cov_plain), np.diag(cov_robust))
    variance[np.any(tiny[:, None] & (np.abs(vt) > 0.3), axis=0)] = np.inf
    scale = np.array([_E_UNIT] + [_F_UNIT] * (n - 1))
    cov = np.where(np.outer(np.isfinite(variance), np.isfinite(variance)), np.maximum(cov_plain, cov_robust), np.inf)
    cov = cov * np.outer(scale, scale)
    t = float(stats.t.ppf(0.975, dof))
    params: list[Parameter] = []
    for j, name in enumerate(names):
        value = x[j] * scale[j]
        std = float(np.sqrt(variance[j]) * scale[j])
        ok = bool(np.isfinite(std))
        if j == 0:
            if ok and std > _E_REL_STD_LIMIT * value:
                ok = False
                warnings.append(
                    f"the data hardly determine the Young's modulus: {value / 1e6:.3g} +- {std / 1e6:.2g} MPa "
                    f"(more than {_E_REL_STD_LIMIT:.0%}); use more or larger steps"
                )
            if min(abs(x[0] - bounds[0]), abs(x[0] - bounds[1])) <= 1e-6 * bounds[1]:
                ok = False
                warnings.append(
                    f"the Young's modulus sits on its bound {x[0]:.4g} MPa (the maker's range "
                    f"{bounds[0]:g}-{bounds[1]:g} MPa): the data ask for a value outside it; "
                    "its interval is not meaningful"
                )
        elif ok and std > _F_STD_LIMIT:
            ok = False
            warnings.append(
                f"the data hardly determine {name}: {value * 1e3:.3g} +- {std * 1e3:.2g} mN (more than "
                f"{_F_STD_LIMIT * 1e3:g} mN): the shapes barely depend on it (e.g. a force along the hanging "
                "catheter) or its steps disagree (unmodelled effects)"
            )
        plain = float(np.sqrt(cov_plain[j, j]) * scale[j]) if np.isfinite(variance[j]) else float("inf")
        robust = float(np.sqrt(max(cov_robust[j, j], 0.0)) * scale[j]) if np.isfinite(variance[j]) else float("inf")
        low, high = float(value - t * std), float(value + t * std)
        if j == 0:  # the modulus is bounded: so is its interval
            low, high = max(low, bounds[0] * scale[0]), min(high, bounds[1] * scale[0])
        params.append(Parameter(name, float(value), std, low, high, ok, plain, robust))
    return params, cov, warnings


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

    See :class:`ResidualCheck`. Costs one forward solve per used step when the fit is
    consistent; otherwise, to name the causes, a finite-difference Jacobian with every
    force axis (four solves per used step more).
    """
    noise = measurement_noise(sessions, plane_axes)
    problem = _Problem(base, sessions, result.used, segments, scheme, (0, 1, 2), 0.0, plane_axes, None)
    problem.cache = {
        s.name: [result.solutions.get(s.name, {}).get(o.index) for o in problem.steps[s.name]] for s in sessions
    }
    x = np.concatenate(
        [[result.youngs_modulus.value / _E_UNIT], *[result.tip_forces[s.name] / _F_UNIT for s in sessions]]
    )
    r = np.concatenate([problem.session_residuals(x, k, True) for k in range(len(sessions))]) * _RESIDUAL_UNIT
    d = len(problem.plane_axes)
    per_step = d * (segments + 1)
    points = np.concatenate([np.arange(i, i + d * segments) for i in range(0, len(r), per_step)])
    residual_rms = float(np.sqrt(np.mean(r[points] ** 2)))
    step_rms: dict[str, dict[int, float]] = {}
    row = 0
    for s in sessions:
        step_rms[s.name] = {}
        for o in problem.steps[s.name]:
            step_rms[s.name][o.index] = float(np.sqrt(np.mean(r[row : row + d * segments] ** 2)))
            row += per_step
    check = ResidualCheck(noise, residual_rms, limit, step_rms)
    if check.consistent:
        return check
    warnings = [f"the fit does not explain the data: {check.summary()}"]
    with_all, axes_warning = _omitted_axes(problem, x, r, points, force_axes, residual_rms)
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
    problem: _Problem, x: np.ndarray, r: np.ndarray, points: np.ndarray, force_axes: str, residual_rms: float
) -> tuple[float | None, str]:
    """(RMS with every force axis fitted, by one Gauss-Newton step; a warning naming the
    left-out axes that would lower the residual markedly, or "")."""
    omitted = [a for a in "xyz" if a not in force_axes]
    if not omitted:
        return None, ""
    J = problem.jacobian(x) * _RESIDUAL_UNIT
    n_sessions = len(problem.sessions)
    # A component the shapes do not depend on to first order (y, out of the image plane, for
    # planar shapes) has a column of finite-difference noise: a linear step along it means nothing.
    force_cols = [1 + 3 * k + j for k in range(n_sessions) for j in range(3)]
    scale = max(float(np.linalg.norm(J[points, c])) for c in force_cols)
    sensitive = {c for c in force_cols if np.linalg.norm(J[points, c]) >= _FIRST_ORDER * scale}
    omitted = [a for a in omitted if any(1 + 3 * k + _AXES[a] in sensitive for k in range(n_sessions))]
    if not omitted:
        return None, ""

    def rms_with(axes: str) -> float:
        cols = [0] + [c for k in range(n_sessions) for a in axes if (c := 1 + 3 * k + _AXES[a]) in sensitive]
        step, *_ = np.linalg.lstsq(J[np.ix_(points, cols)], -r[points], rcond=None)
        return float(np.sqrt(np.mean((r[points] + J[np.ix_(points, cols)] @ step) ** 2)))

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
        f"bring the residual from {residual_rms * 1e3:.3f} mm to about {rms_with(axes) * 1e3:.3f} mm"
    )
