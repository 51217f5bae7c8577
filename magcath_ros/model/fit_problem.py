"""The least-squares problem of a fit: sessions, the steps used, residuals and their Jacobian.

* **Steps.** Per session the rest step and ``steps`` others spread evenly over the session
  (:func:`select_steps`); the rest are held out.
* **Residuals.** Per used step, in the image plane (x and z, in mm): each picked point
  between the clamp and the tip minus its nearest point on the model's centreline
  (:meth:`FitProblem.centreline`), the tip pick minus the model's tip, and that tip
  difference once more, times ``tip_weight`` (the tip error of Section IV-D). The paper's
  errors (Section IV-D, :mod:`magcath_ros.model.evaluation`) match the picks to the end
  points by chord length along the picked polyline; a fit departs from that on purpose.
  Picks closer together than their noise zig-zag and lengthen every chord at random, and
  the chord lengths then slide the matched points along the shape: at 50 picks and 1 mm
  of noise the tip forces came out worse determined than from 19 picks
  (``bench/results/fit_coverage_before_nearest.md``). The distance to the nearest point
  does not depend on where along the shape a pick lies, nor on any other pick, so each
  pick's noise enters its own residual only, across the shape. The first pick is the
  clamp, which the model holds fixed: it is no residual.
* **Solves.** Each session's steps are solved in time order, each warm-started from the
  same step's last converged solution (or the step before), as the currents were ramped
  (:func:`predict`).
* **Jacobian.** Forward differences of warm-started solves, column by column; a session's
  rows depend only on the shared parameters and its own, and the residuals at the point
  itself are reused from the evaluation the optimiser has just made there.

No ROS imports; residuals in mm, parameters in the optimiser's units
(:mod:`magcath_ros.model.fit_parameters`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from magcath_ros.model.discretisation import node_arc_lengths
from magcath_ros.model.equilibrium import SCHEME_ORDER
from magcath_ros.model.evaluation import chord_fractions, project
from magcath_ros.model.fit_parameters import Parameterisation
from magcath_ros.model.solver import DeflectionModel, Solution

RESIDUAL_UNIT = 1.0e-3  # residuals in mm
CENTRELINE_REFINE = 4  # points per segment of the centreline that the picks are measured against
FINER = 2  # the noise-free picks' shapes have this many times the fit's segments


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


def select_steps(steps: Sequence[Observation], count: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(used, held out) step indices: the first rest step plus ``count`` others evenly spread.

    ``ValueError`` if the session has no rest step (the rest shape fixes its rest force or curvature).
    """
    if count < 0:
        raise ValueError(f"--steps must not be negative, got {count}")
    rest = next((s.index for s in steps if s.is_rest), None)
    if rest is None:
        raise ValueError("no rest step (all currents zero): the session's rest shape cannot be fitted")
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


class FitProblem:
    """Residuals (mm) of the used steps at a parameter vector, and their Jacobian."""

    def __init__(
        self,
        parameters: Parameterisation,
        sessions: Sequence[SessionData],
        used: dict[str, tuple[int, ...]],
        segments: int,
        scheme: str,
        tip_weight: float,
        plane_axes: Sequence[int],
        progress: Callable[[str], None] | None = None,
    ) -> None:
        self.parameters = parameters
        self.segments, self.scheme = segments, scheme
        self.tip_weight, self.plane_axes = tip_weight, tuple(plane_axes)
        self.progress = progress
        self.sessions = list(sessions)
        self.steps = {s.name: [o for o in s.steps if o.index in used[s.name]] for s in sessions}
        # The split depends on where the sections and pieces are, not on the values.
        self.arc_lengths = node_arc_lengths(parameters.catheter(np.zeros(len(parameters.specs)), 0), segments)
        self.picked = {
            name: [project(o.measured, plane_axes) / RESIDUAL_UNIT for o in obs] for name, obs in self.steps.items()
        }
        self.cache: dict[str, list[Solution | None]] = {n: [None] * len(o) for n, o in self.steps.items()}
        self.evaluations = 0
        self.failures: list[str] = []
        self._last: tuple[np.ndarray, list[np.ndarray]] | None = None

    def model(self, x: np.ndarray, k: int) -> DeflectionModel:
        """Session ``k``'s model at ``x``."""
        return DeflectionModel(self.parameters.catheter(x, k), self.segments, self.scheme)

    def session_residuals(self, x: np.ndarray, k: int, keep: bool) -> np.ndarray:
        """Residuals (mm) of session k at ``x``; ``keep`` stores the solutions as warm starts."""
        s = self.sessions[k]
        sols = predict(self.model(x, k), self.steps[s.name], self.cache[s.name])
        parts = []
        for sol, picked, obs in zip(sols, self.picked[s.name], self.steps[s.name], strict=True):
            if not sol.converged:
                self.failures.append(f"{s.name} step {obs.index}: {sol.message}")
            parts.append(shape_residuals(picked, self.centreline(sol), self.tip_weight))
        if keep:
            self.cache[s.name] = [sol if sol.converged else None for sol in sols]
        return np.concatenate(parts)

    def _blocks(self, x: np.ndarray) -> list[np.ndarray]:
        if self._last is not None and np.array_equal(self._last[0], x):
            return self._last[1]
        blocks = [self.session_residuals(x, k, True) for k in range(len(self.sessions))]
        self._last = (x.copy(), blocks)
        return blocks

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """All residuals (mm) at ``x``, session after session, step after step."""
        self.evaluations += 1
        r = np.concatenate(self._blocks(x))
        if self.progress is not None:
            self.progress(f"evaluation {self.evaluations}: RMS residual {np.sqrt(np.mean(r**2)):.4f} mm")
        return r

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Forward differences (mm per optimiser unit); a session's rows move with the
        shared parameters and its own only."""
        blocks = self._blocks(x)
        J = np.zeros((sum(len(b) for b in blocks), len(x)))
        row = 0
        for k, r0 in enumerate(blocks):
            rows = slice(row, row + len(r0))
            row += len(r0)
            for j in self.parameters.columns(k):
                h = self.parameters.specs[j].fd_step
                xj = x.copy()
                xj[j] += h
                J[rows, j] = (self.session_residuals(xj, k, False) - r0) / h
        return J

    def centreline(self, solution: Solution) -> np.ndarray:
        """The model's centreline in the image plane (mm) that the picks are measured against:
        :func:`centreline_at` :data:`CENTRELINE_REFINE` points per segment. The end points'
        polyline alone sags inside a bent shape by kappa h^2 / 8, on the same side at every
        pick, which a fit of hundreds of picks sees."""
        arcs = self.arc_lengths
        at = (arcs[:-1, None] + np.diff(arcs)[:, None] * np.arange(CENTRELINE_REFINE) / CENTRELINE_REFINE).ravel()
        return centreline_at(solution, arcs, np.append(at, arcs[-1]), self.plane_axes) / RESIDUAL_UNIT

    @property
    def refinement_gain(self) -> float:
        """How much smaller the discretisation error is at :data:`FINER` times the segments:
        FINER^p for the scheme's order p (:data:`SCHEME_ORDER`)."""
        return float(FINER) ** SCHEME_ORDER[self.scheme]

    def pick_maps(self, clean: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Per used step, d(its residual rows, mm)/d(its picks after the clamp, image plane,
        mm) at the noise-free picks ``clean`` (:meth:`noise_free_picks`): a pick's error moves
        its own residual only, across the shape (I - t t^T, t the shape's unit tangent there),
        and the tip's in full. First order in the error times the shape's curvature: a
        millimetre of noise at a curvature of 20 1/m is 10 um off."""
        out = []
        for picks in clean:
            K, d = picks.shape
            M = np.zeros((d * K, d * (K - 1)))  # rows of shape_residuals; columns picks 1..K-1
            tangents = picks[2:] - picks[:-2]
            tangents /= np.maximum(np.linalg.norm(tangents, axis=1), 1e-300)[:, None]
            for j, t in enumerate(tangents):
                M[d * j : d * (j + 1), d * j : d * (j + 1)] = np.eye(d) - np.outer(t, t)
            M[d * (K - 2) : d * (K - 1), -d:] = np.eye(d)
            M[d * (K - 1) :, -d:] = self.tip_weight * np.eye(d)
            out.append(M)
        return out

    def noise_free_picks(self, x: np.ndarray) -> list[np.ndarray]:
        """Per used step, the picks (image plane, mm) a noise-free measurement of the fitted
        shape at ``x`` would give: the shape solved :data:`FINER` times finer (the model's own
        discretisation error), picked at the measured points' arc fractions, smoothed over
        the pick index (:func:`smooth_fractions`). A finer solve that does not converge is
        recorded in :attr:`failures`: its shape, and the discretisation error from it, is not
        to be trusted."""
        out = []
        for k, s in enumerate(self.sessions):
            fine_model = DeflectionModel(self.parameters.catheter(x, k), FINER * self.segments, self.scheme)
            for o, f in zip(self.steps[s.name], predict(fine_model, self.steps[s.name]), strict=True):
                if not f.converged:
                    self.failures.append(f"{s.name} step {o.index} at {fine_model.segments} segments: {f.message}")
                arcs = fine_model.arc_lengths
                at = smooth_fractions(chord_fractions(project(o.measured, self.plane_axes))) * arcs[-1]
                out.append(centreline_at(f, arcs, at, self.plane_axes) / RESIDUAL_UNIT)
        return out

    def systematic_residuals(self, x: np.ndarray, clean: Sequence[np.ndarray]) -> np.ndarray:
        """The residuals (mm) that a noise-free measurement of the converged shapes at ``x``
        would leave against this model's: the error of the model's discretisation. The
        noise-free picks ``clean`` (:meth:`noise_free_picks`) of the shapes solved
        :data:`FINER` = 2 times as finely leave (1 - 2^-p) of it for a scheme of order p
        (:data:`SCHEME_ORDER`), the rest being the finer shapes' own; Richardson's
        extrapolation scales them by 2^p / (2^p - 1). Without it the scatter test's null
        lacked a quarter of the midpoint scheme's discretisation and fired too often where
        the noise is low (``docs/sessions_and_fit.md``)."""
        richardson = self.refinement_gain / (self.refinement_gain - 1.0)
        parts = []
        for k, s in enumerate(self.sessions):
            for c in predict(self.model(x, k), self.steps[s.name], self.cache[s.name]):
                parts.append(shape_residuals(clean[len(parts)], self.centreline(c), self.tip_weight))
        return richardson * np.concatenate(parts)

    def observations(self) -> list[Observation]:
        """The used steps, session after session, in the residuals' order."""
        return [o for s in self.sessions for o in self.steps[s.name]]

    def step_rows(self) -> list[slice]:
        """The residual rows of each used step, in order."""
        out, row = [], 0
        for o in self.observations():
            per_step = len(self.plane_axes) * len(o.measured)  # the picks after the clamp and the tip once more
            out.append(slice(row, row + per_step))
            row += per_step
        return out

    def point_rows(self) -> np.ndarray:
        """The residual rows of the picks and the tip, without the tip's weighted copy."""
        d = len(self.plane_axes)
        return np.concatenate([np.arange(rows.start, rows.stop - d) for rows in self.step_rows()])

    def rms(self, r: np.ndarray) -> float:
        """The RMS of residuals ``r`` (as :meth:`residuals` orders them) per measured
        coordinate (:meth:`observation_count`): each inner pick's offset across the shape and
        the tip's every axis, without the tip's weighted copy; in ``r``'s unit."""
        return float(np.sqrt(np.sum(r[self.point_rows()] ** 2) / max(self.observation_count(), 1)))

    def observation_count(self) -> int:
        """The independent measured coordinates behind the residuals: per used step, the
        distance across the shape of each pick between the clamp and the tip (the plane's
        axes less one), and the tip's every axis."""
        d = len(self.plane_axes)
        return sum((d - 1) * (len(o.measured) - 2) + d for o in self.observations())


def picking_draws(maps: Sequence[np.ndarray], noise: Sequence[np.ndarray]) -> np.ndarray:
    """(m, draws) residual changes (mm) that picking errors ``noise`` (draws, K, d) per step
    (mm, one array per used step) cause through the steps' ``maps``
    (:meth:`FitProblem.pick_maps`); the clamp's pick is no residual, so its error is none."""
    return np.vstack([M @ e[:, 1:].reshape(len(e), -1).T for M, e in zip(maps, noise, strict=True)])


def smooth_fractions(fractions: np.ndarray) -> np.ndarray:
    """The picks' arc fractions (K,) without their noise: f(t) = t + t (1 - t) (a + b t) over
    the pick index t in [0, 1], fitted by least squares (0 and 1 at the ends, as they are).

    A pick's error along the curve moves its chord fraction; taken as it is, the noise-free
    picks would carry that error and the noise drawn on them would carry it again, their
    chords made uneven, the shorter ones lengthened by the noise more than the data's. A
    pick spacing that varies smoothly along the shape is kept.
    """
    f = np.asarray(fractions, dtype=float)
    t = np.linspace(0.0, 1.0, len(f))
    basis = np.column_stack([t * (1.0 - t), t**2 * (1.0 - t)])
    coefficients = np.linalg.lstsq(basis, f - t, rcond=None)[0]
    return np.clip(np.maximum.accumulate(t + basis @ coefficients), 0.0, 1.0)


def centreline_at(solution: Solution, arc_lengths: np.ndarray, at: np.ndarray, plane_axes: Sequence[int]) -> np.ndarray:
    """The image-plane points (M, d) of a solution's centreline at the arc lengths ``at`` (M,),
    its segments ending at ``arc_lengths`` (N+1,) (m): in each segment the cubic (Hermite)
    through its end points with their frames' tangents (their z axes). A planar segment of
    curvature kappa and length h departs from its constant-curvature arc by about
    kappa^3 h^4 / 384 (0.02 um at 20 1/m and the prototype's 27 segments), where the chord
    sags by kappa h^2 / 8 (86 um)."""
    p = project(solution.positions, plane_axes)
    t = project(solution.rotations[:, :, 2], plane_axes)
    k = np.clip(np.searchsorted(arc_lengths, at, side="right") - 1, 0, len(arc_lengths) - 2)
    h = (arc_lengths[k + 1] - arc_lengths[k])[:, None]
    u = (np.asarray(at, dtype=float)[:, None] - arc_lengths[k][:, None]) / h
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, 3 * u**2 - 2 * u**3, u**3 - u**2
    return h00 * p[k] + h10 * h * t[k] + h01 * p[k + 1] + h11 * h * t[k + 1]


def nearest_points(points: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """The points (M, d) of the polyline through ``nodes`` (P, d) nearest to each of ``points`` (M, d).

    The whole polyline is searched: a shape that came back to within a pick's noise of
    itself would need the search limited to near the pick's place along it.
    """
    starts, chords = nodes[:-1], np.diff(nodes, axis=0)
    lengths2 = np.maximum(np.einsum("ij,ij->i", chords, chords), 1e-300)
    offsets = points[:, None, :] - starts[None]
    along = np.clip(np.einsum("mij,ij->mi", offsets, chords) / lengths2, 0.0, 1.0)
    feet = starts[None] + along[..., None] * chords[None]
    nearest = np.argmin(np.sum((points[:, None, :] - feet) ** 2, axis=2), axis=1)
    return feet[np.arange(len(points)), nearest]


def shape_residuals(picks: np.ndarray, curve: np.ndarray, tip_weight: float) -> np.ndarray:
    """(d K,) residuals of one step (module docstring): picks 1..K-2 of ``picks`` (K, d) minus
    their nearest points on the model's centreline ``curve`` (P, d, clamp to tip), the tip
    pick minus the curve's end, and that times ``tip_weight``."""
    inner = picks[1:-1] - nearest_points(picks[1:-1], curve)
    tip = picks[-1] - curve[-1]
    return np.concatenate([inner.reshape(-1), tip, tip_weight * tip])
