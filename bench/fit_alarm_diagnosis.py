"""Why does the scatter test of the fit fire on sound fits more often than it should? (issue 22)

Experiments that separate the candidate causes, per setting (picks, clamp, noise) and per
source of the data:

* ``rod``: the sessions of :mod:`bench.independent` (the Kirchhoff rod);
* ``model``: the same sessions, currents, secret E and tip forces, the true shapes from
  our own :class:`~magcath_ros.model.solver.DeflectionModel` at ``FINE`` segments, picked
  and noised the same way. A false-alarm rate near the stated one here and not on the rod
  puts the excess on the mismatch between the rod and the model; a high rate on both puts
  it on the test itself;
* ``model54``: the same at twice the fit's segments, the very shapes from which the test's
  null takes the discretisation residuals r_sys: there the null's systematic part is exact.

For every fit it records, next to the exit code, where the data's statistics fall in the
test's own null distribution (:func:`magcath_ros.model.fit_uncertainty.covariances`): each
tested parameter's p-value (the share of null draws whose scatter ratio is at least the
data's) and the session agreement's; a correct null makes them uniform, so the share
below 1 % and 5 % per parameter, and the tail, tell which parameter is off. It also
records the fit's sigma against the true noise, the Gauss-Newton step left at the fit
(in noise standard deviations: the residuals' part along J's columns, which the null
removes), and the p-values again against a null whose draws go through the exact
(nonlinear) matching instead of its linearisation.

    PYTHONPATH=. python bench/fit_alarm_diagnosis.py [--trials 100] [--settings 50,exact,1 19,exact,0.2]
        [--sources model54 rod model]

It diagnoses the test of adff831 (the null through the matching linearised at the noisy
picks) and runs against that tree (with ``bench/model_truths.py`` copied in): the fit has
not matched picks by chord length since (:mod:`magcath_ros.model.fit_problem`). Writes
``bench/results/fit_alarm_diagnosis.md`` (or ``--output``) after each row.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench import independent
from bench.fit_coverage import SEGMENTS, one_fit, share
from bench.model_truths import FINE, model_truths
from magcath_ros.model import fit_uncertainty, load_catheter
from magcath_ros.model.evaluation import chord_fractions, project, resample_polyline
from magcath_ros.model.fit_problem import RESIDUAL_UNIT, matching_map

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
SEED = 20261221


class Recorder:
    """Wraps :func:`fit_uncertainty.covariances` to keep what the test saw."""

    def __init__(self) -> None:
        self.original = fit_uncertainty.covariances
        self.last = None

    def __call__(self, problem, x, J, r, warnings):
        systematic = problem.systematic_residuals(x)
        problem.systematic_residuals = lambda _x: systematic  # solved once per fit
        c = self.original(problem, x, J, r, warnings)
        self.last = (problem, x, J, r, c, systematic)
        return c


def diagnose(problem, x, J, r, c, systematic) -> dict:
    """The data's statistics against the test's null (module docstring); ``c`` the fit's
    :class:`~magcath_ros.model.fit_uncertainty.Covariances`, ``systematic`` its r_sys (mm)."""
    n = J.shape[1]
    fu = fit_uncertainty
    tested = ~c.undetermined
    G = np.linalg.pinv(J.T @ J)
    rows, maps = problem.step_rows(), problem.pick_maps()
    trace = sum(float(np.sum(A * A)) for A in maps)
    spread = sum((A.T @ J[sl]).T @ (A.T @ J[sl]) for sl, A in zip(rows, maps, strict=True))
    free = trace - float(np.trace(G @ spread))
    sigma2 = float(r @ r) / free
    unit_noise = np.diag(G @ spread @ G)
    systematic = systematic / np.sqrt(sigma2)

    def ratios(R):
        R = R / np.sqrt(np.sum(R**2, axis=0) / free)
        return fu._ratios(J, G, rows, R, unit_noise), R

    data, _ = ratios((r / np.sqrt(sigma2))[:, None])
    # The residual the null removes: the Gauss-Newton step left at the fit, in noise stds.
    step = -(G @ (J.T @ r)) / np.sqrt(sigma2 * unit_noise)
    projected, _ = ratios((r - J @ (G @ (J.T @ r)))[:, None] / np.sqrt(sigma2))
    null, null_unit = ratios(fu._null_residuals(J, G, maps, systematic))
    sessions = fu.SessionAgreement(problem, J, maps, tested)
    p_session = float("nan")
    if sessions.tested:
        p_session = float(
            np.mean(sessions.statistic(null_unit) >= sessions.statistic((r / np.sqrt(sigma2))[:, None])[0])
        )
    # The null again, its draws through the exact matching (picks of the fitted shapes).
    exact = exact_null(problem, x, J, G, systematic * np.sqrt(sigma2), np.sqrt(sigma2), draws=200)
    exact_r, _ = ratios(exact)
    # The null through the linearised matching, linearised at the fitted shapes' picks
    # instead of at the noisy picks.
    clean_maps = clean_pick_maps(problem)
    clean_spread = sum((A.T @ J[sl]).T @ (A.T @ J[sl]) for sl, A in zip(rows, clean_maps, strict=True))
    clean_unit = np.diag(G @ clean_spread @ G)
    clean_free = sum(float(np.sum(A * A)) for A in clean_maps) - float(np.trace(G @ clean_spread))
    R = fu._null_residuals(J, G, clean_maps, systematic)
    R = R / np.sqrt(np.sum(R**2, axis=0) / clean_free)
    clean_r = fu._ratios(J, G, rows, R, clean_unit)
    d = (r / np.sqrt(float(r @ r) / clean_free))[:, None]
    clean_data = fu._ratios(J, G, rows, d, clean_unit)
    p_clean = np.array([np.mean(clean_r[:, j] >= clean_data[0, j]) for j in range(n)])
    p = np.array([np.mean(null[:, j] >= data[0, j]) for j in range(n)])
    p_exact = np.array([np.mean(exact_r[:, j] >= data[0, j]) for j in range(n)])
    p_projected = np.array([np.mean(null[:, j] >= projected[0, j]) for j in range(n)])
    return {
        "names": problem.parameters.names, "tested": tested, "p": p, "p_exact": p_exact, "p_clean": p_clean,
        "p_projected": p_projected,
        "p_session": p_session, "sigma": np.sqrt(sigma2), "step": step, "discrepant": c.discrepant,
        "null_mean": null.mean(axis=0), "exact_mean": exact_r.mean(axis=0),
    }  # fmt: skip


def clean_pick_maps(problem) -> list[np.ndarray]:
    """:meth:`FitProblem.pick_maps`, the matching linearised at the fitted shapes picked at
    the measured points' chord fractions rather than at the noisy picks."""
    d = len(problem.plane_axes)
    fractions = problem.arc_lengths / problem.arc_lengths[-1]
    out = []
    for s in problem.sessions:
        for o, sol in zip(problem.steps[s.name], problem.cache[s.name], strict=True):
            picked = project(o.measured, problem.plane_axes)
            shape = project(sol.positions, problem.plane_axes) / RESIDUAL_UNIT
            clean = resample_polyline(shape, chord_fractions(picked))
            M = matching_map(clean, fractions)[d:]
            if np.all(np.abs(picked[0]) <= 1e-12):
                M = M[:, d:]
            out.append(np.vstack([M, problem.tip_weight * M[-d:]]))
    return out


def exact_null(problem, x, J, G, systematic, sigma, draws: int) -> np.ndarray:
    """(m, draws) residuals of fresh picks of the fitted shapes (interpolated on their own
    polyline at the picks' arc fractions), noised by ``sigma`` (mm) and matched exactly,
    plus ``systematic``, projected off J."""
    rng = np.random.default_rng(7)
    fractions = problem.arc_lengths / problem.arc_lengths[-1]
    out = []
    for s in problem.sessions:
        for o, sol in zip(problem.steps[s.name], problem.cache[s.name], strict=True):
            shape = project(sol.positions, problem.plane_axes) / RESIDUAL_UNIT
            K = len(o.measured)
            picked = resample_polyline(shape, np.linspace(0.0, 1.0, K))
            clean = resample_polyline(picked, fractions)[1:]
            exact_clamp = np.all(np.abs(project(o.measured, problem.plane_axes)[0]) <= 1e-12)
            block = np.zeros(((len(fractions) - 1) * 2 + 2, draws))
            for d in range(draws):
                e = rng.standard_normal(picked.shape) * sigma
                if exact_clamp:
                    e[0] = 0.0
                diff = resample_polyline(picked + e, fractions)[1:] - clean
                block[:, d] = np.concatenate([diff.reshape(-1), problem.tip_weight * diff[-1]])
            out.append(block)
    R = np.vstack(out) + systematic[:, None]
    return R - J @ (G @ (J.T @ R))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--settings", nargs="+", default=["19,exact,0.2", "50,exact,1"])
    parser.add_argument("--sources", nargs="+", default=["rod", "model"])
    parser.add_argument("--output", type=Path, default=RESULTS / "fit_alarm_diagnosis.md")
    args = parser.parse_args()
    catheter = load_catheter(ROOT / "msg_config" / "prototype.yaml")
    recorder = Recorder()
    fit_uncertainty.covariances = recorder
    sources = {
        "rod": independent.truths,
        "model": lambda: model_truths(catheter),
        "model54": lambda: model_truths(catheter, 2 * SEGMENTS),  # exactly what r_sys assumes
    }
    lines = [
        f"{args.trials} trials per setting and source, seed {SEED}; p-values of the data's scatter ratios in the "
        "test's null (uniform if the null is right): share of trials below 1 % / 5 %, per parameter; "
        f"the model's data from DeflectionModel at N = {FINE}. Machine shared (load average ~9 on 2 cores).",
        "",
        "| source | picks | clamp | noise (mm) | exit 3 | scatter flags | session p<5% | parameter: p<1% / p<5% "
        "(linear null) | same, exact-matching null | same, linearised at the fitted shapes "
        "| same, data projected off J | sigma / truth "
        "| median abs GN step (std) |",
        "|---|---:|---|---:|---:|---:|---:|---|---|---|---|---:|---:|",
    ]
    start = time.perf_counter()
    for source in args.sources:
        truths = sources[source]()
        for setting in args.settings:
            picks, clamp, noise = setting.split(",")
            picks, noisy, noise = int(picks), clamp == "noisy", float(noise)
            codes, found = [], []
            for t in range(args.trials):
                sessions = independent.measure(truths, catheter.coil_names, picks=picks, noise=noise * 1e-3,
                                               noisy_clamp=noisy, seed=[SEED, picks, int(noisy), t])  # fmt: skip
                _, _, code = one_fit(catheter, sessions)
                codes.append(code)
                found.append(diagnose(*recorder.last))
            names = found[0]["names"]
            tested = found[0]["tested"]

            def tails(key: str, found=found, names=names, tested=tested) -> str:
                P = np.array([f[key] for f in found])
                return ", ".join(
                    f"{_short(names[j])} {np.mean(P[:, j] < 0.01):.0%}/{np.mean(P[:, j] < 0.05):.0%}"
                    for j in range(len(names)) if tested[j]
                )  # fmt: skip

            scatter = sum(bool(np.any(f["discrepant"])) for f in found)
            session = np.mean([f["p_session"] < 0.05 for f in found])
            sigma = np.median([f["sigma"] for f in found]) / noise
            step = np.median(np.abs(np.array([f["step"] for f in found])))
            lines.append(
                f"| {source} | {picks} | {clamp} | {noise:g} | {share(sum(c == 3 for c in codes), args.trials)} "
                f"| {scatter} | {session:.0%} | {tails('p')} | {tails('p_exact')} | {tails('p_clean')} "
                f"| {tails('p_projected')} "
                f"| {sigma:.3f} | {step:.3f} |"
            )
            print(lines[-1], f"({time.perf_counter() - start:.0f} s)", flush=True)
            args.output.parent.mkdir(parents=True, exist_ok=True)
            args.output.write_text("\n".join(lines) + "\n")  # after each row: a stopped run keeps its rows
    print(f"wrote {args.output}")


def _short(name: str) -> str:
    return name.replace("youngs_modulus", "E").replace("tip_force_", "F").replace("[ramp_", "").replace("]", "")


if __name__ == "__main__":
    main()
