"""The least-squares problem of a fit: sessions, the steps used, residuals and their Jacobian.

* **Steps.** Per session the rest step and ``steps`` others spread evenly over the session
  (:func:`select_steps`); the rest are held out.
* **Residuals.** Per used step, the image-plane differences (x and z, in mm) between the
  measured points matched to the segment end points 1..N (Section IV-D, see
  :mod:`magcath_ros.model.evaluation`) and the model's end points; the tip's difference
  enters once more, times ``tip_weight`` (the tip error of Section IV-D).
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
from magcath_ros.model.evaluation import chord_fractions, match_measured, project, resample_polyline
from magcath_ros.model.fit_parameters import Parameterisation
from magcath_ros.model.solver import DeflectionModel, Solution

RESIDUAL_UNIT = 1.0e-3  # residuals in mm
EXACT_CLAMP = 1.0e-12  # m: a first pick this close to the clamp was set there, not picked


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
        arcs = node_arc_lengths(parameters.catheter(np.zeros(len(parameters.specs)), 0), segments)
        self.arc_lengths = arcs
        self.matched = {
            name: [match_measured(o.measured, arcs, plane_axes)[1:] for o in obs] for name, obs in self.steps.items()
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
        for sol, matched, obs in zip(sols, self.matched[s.name], self.steps[s.name], strict=True):
            if not sol.converged:
                self.failures.append(f"{s.name} step {obs.index}: {sol.message}")
            diff = (matched - project(sol.positions, self.plane_axes)[1:]) / RESIDUAL_UNIT
            parts += [diff.reshape(-1), self.tip_weight * diff[-1]]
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

    def pick_maps(self) -> list[np.ndarray]:
        """Per used step, d(its residual rows, mm)/d(its picked points' image-plane coordinates,
        mm): how picking errors enter the residuals (:func:`matching_map`), through the two
        picks around each matched point and through the chord lengths that place it.

        A first pick exactly at the clamp (the base frame's origin, within
        :data:`EXACT_CLAMP`) was not picked but set there: it carries no noise, and its
        columns are left out. Any other first pick is a noisy pick like the rest.
        """
        d = len(self.plane_axes)
        out = []
        for obs in self.steps.values():
            for o in obs:
                picked = project(o.measured, self.plane_axes)
                M = matching_map(picked, self.arc_lengths / self.arc_lengths[-1])[d:]  # the clamp is no residual
                if np.all(np.abs(picked[0]) <= EXACT_CLAMP):
                    M = M[:, d:]
                out.append(np.vstack([M, self.tip_weight * M[-d:]]))
        return out

    def noise_free_picks(self, x: np.ndarray, refine: int = 2) -> list[np.ndarray]:
        """Per used step, the picks (image plane, mm) a noise-free measurement of the fitted
        shape at ``x`` would give: the shape solved ``refine`` times finer (the model's own
        discretisation error), picked at the measured points' arc fractions, smoothed over
        the pick index (:func:`smooth_fractions`)."""
        out = []
        for k, s in enumerate(self.sessions):
            fine_model = DeflectionModel(self.parameters.catheter(x, k), refine * self.segments, self.scheme)
            for o, f in zip(self.steps[s.name], predict(fine_model, self.steps[s.name]), strict=True):
                arcs = fine_model.arc_lengths
                at = smooth_fractions(chord_fractions(project(o.measured, self.plane_axes))) * arcs[-1]
                picks = np.column_stack([np.interp(at, arcs, f.positions[:, j]) for j in self.plane_axes])
                out.append(picks / RESIDUAL_UNIT)
        return out

    def systematic_residuals(self, x: np.ndarray, clean: Sequence[np.ndarray]) -> np.ndarray:
        """The residuals (mm) that the noise-free picks ``clean`` (:meth:`noise_free_picks`)
        would leave at ``x``: the error of the model's discretisation and of sampling a
        centreline at K points, matched like the data, against this model's prediction."""
        parts, fractions, i = [], self.arc_lengths / self.arc_lengths[-1], 0
        for k, s in enumerate(self.sessions):
            coarse = predict(self.model(x, k), self.steps[s.name], self.cache[s.name])
            for c in coarse:
                matched = resample_polyline(clean[i], fractions)[1:]
                i += 1
                diff = matched - project(c.positions, self.plane_axes)[1:] / RESIDUAL_UNIT
                parts += [diff.reshape(-1), self.tip_weight * diff[-1]]
        return np.concatenate(parts)

    def picking_draws(self, clean: Sequence[np.ndarray], noise: np.ndarray) -> np.ndarray:
        """(m, draws) residual changes (mm) that picking errors ``noise`` (draws, K, d) per step
        (mm, one array per used step) cause through the exact matching: the noise-free picks
        ``clean`` plus the errors, matched, minus the noise-free picks matched. A first pick
        at the clamp (:data:`EXACT_CLAMP`) was set, not picked: it gets no error."""
        fractions = self.arc_lengths / self.arc_lengths[-1]
        parts = []
        for obs, (picks, e) in zip(self.observations(), zip(clean, noise, strict=True), strict=True):
            e = e.copy()
            if np.all(np.abs(project(obs.measured, self.plane_axes)[0]) <= EXACT_CLAMP):
                e[:, 0] = 0.0
            moved = resample_many(picks[None] + e, fractions)[:, 1:] - resample_polyline(picks, fractions)[None, 1:]
            draws = moved.reshape(len(e), -1)
            parts.append(np.hstack([draws, self.tip_weight * moved[:, -1]]).T)
        return np.vstack(parts)

    def observations(self) -> list[Observation]:
        """The used steps, session after session, in the residuals' order."""
        return [o for s in self.sessions for o in self.steps[s.name]]

    def step_rows(self) -> list[slice]:
        """The residual rows of each used step, in order."""
        out, row = [], 0
        per_step = len(self.plane_axes) * (self.segments + 1)  # N end points and the tip once more
        for s in self.sessions:
            for _ in self.steps[s.name]:
                out.append(slice(row, row + per_step))
                row += per_step
        return out

    def observation_count(self) -> int:
        """The independent measured coordinates behind the residuals: per used step, the
        picked points after the clamp (at most N, the points matched), times the plane's axes."""
        return sum(
            len(self.plane_axes) * min(len(o.measured) - 1, self.segments) for obs in self.steps.values() for o in obs
        )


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


def resample_many(points: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """:func:`~magcath_ros.model.evaluation.resample_polyline` of many polylines at once:
    ``points`` (D, K, d) resampled at ``fractions`` (M,) of each one's chord length, (D, M, d)."""
    p = np.asarray(points, dtype=float)
    D, K, _ = p.shape
    lengths = np.linalg.norm(np.diff(p, axis=1), axis=2)
    cumulative = np.concatenate([np.zeros((D, 1)), np.cumsum(lengths, axis=1)], axis=1)
    target = np.clip(np.asarray(fractions, dtype=float), 0.0, 1.0)[None, :] * cumulative[:, -1:]
    # One search over all polylines: each one's cumulative lengths offset above the last's.
    offset = (np.arange(D) * (2.0 * cumulative[:, -1].max() + 1.0))[:, None]
    flat = np.searchsorted((cumulative + offset).ravel(), (target + offset).ravel(), side="right") - 1
    i = np.clip(flat.reshape(target.shape) - np.arange(D)[:, None] * K, 0, K - 2)
    rows = np.arange(D)[:, None]
    chord = lengths[rows, i]
    w = np.divide(target - cumulative[rows, i], chord, out=np.zeros_like(target), where=chord > 0.0)
    return p[rows, i] + w[..., None] * (p[rows, i + 1] - p[rows, i])


def matching_map(points: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """d(the polyline through ``points`` (K, d) resampled at ``fractions`` (M,) of its chord
    length)/d(points), (M d, K d), row- and column-major by point then coordinate: the
    linearisation of :func:`~magcath_ros.model.evaluation.resample_polyline`.

    A matched point m = p_i + (f C - c_i) u_i lies on chord i (unit vector u_i, length l_i,
    cumulative length c_i, total C). A pick moves it directly (the two picks around it) and
    through the chord lengths: dc_i = sum_{k<i} u_k . (dp_{k+1} - dp_k), dC the same sum over
    every chord, so a pick's error along the curve, at the clamp and the tip above all, slides
    every matched point along the shape. Holding the chord lengths fixed misses that part:
    it is the error that correlates a shape's residuals from end to end.
    """
    p = np.asarray(points, dtype=float)
    K, d = p.shape
    chords = np.diff(p, axis=0)
    lengths = np.linalg.norm(chords, axis=1)
    u = chords / np.where(lengths > 0.0, lengths, 1.0)[:, None]
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    total = cumulative[-1]
    dl = np.zeros((K - 1, K, d))  # d(chord length k)/d(pick, coordinate)
    rows = np.arange(K - 1)
    dl[rows, rows] = -u
    dl[rows, rows + 1] = u
    dc = np.concatenate([np.zeros((1, K, d)), np.cumsum(dl, axis=0)])  # d(cumulative length i)
    f = np.clip(np.asarray(fractions, dtype=float), 0.0, 1.0)
    target = f * total
    i = np.clip(np.searchsorted(cumulative, target, side="right") - 1, 0, K - 2)
    w = np.divide(target - cumulative[i], lengths[i], out=np.zeros_like(target), where=lengths[i] > 0.0)
    out = np.zeros((len(f), d, K, d))
    eye = np.eye(d)
    for m, (j, wj) in enumerate(zip(i, w, strict=True)):
        uu = np.outer(u[j], u[j])
        out[m, :, j] += (1.0 - wj) * eye + wj * uu
        out[m, :, j + 1] += wj * (eye - uu)
        out[m] += u[j][:, None, None] * (f[m] * dc[-1] - dc[j])[None]
    return out.reshape(len(f) * d, K * d)
