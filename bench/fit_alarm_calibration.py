"""Is the scatter test's null right, or only its threshold's sampling? (issue 22, 19 picks)

For every fit of :mod:`bench.fit_coverage`'s trials (the same seeds, so the same data and
the same verdicts) this compares the test that ``magcath fit`` runs
(:func:`magcath_ros.model.fit_uncertainty.covariances`: thresholds from its 1000 seeded
draws of picking noise) with the same null drawn ``--draws`` times afresh (another seed):

* **threshold's sampling**: the share of the fresh draws that the fit's thresholds flag.
  A null without error gives 5 % (:data:`~magcath_ros.model.fit_uncertainty.FAMILY_FALSE_ALARM`);
  more means the 1000 draws set thresholds too low;
* **the null itself**: the data's family-wise p-value in the fresh draws (the smallest of
  its per-statistic p-values, ranked among the fresh draws' own smallest). A null that
  describes the data makes it uniform over the trials: below 5 % in 5 % of them; more
  means the null misses something in the data, and which statistic's p-values are low says
  what;
* the same two for the **draws' noise estimate**: each draw in units of its own sigma
  (its |r|^2 less the systematic part's, over the noise's share), as the data's sigma is
  estimated, instead of scaled to the data's |r| with the systematic part.

    PYTHONPATH=. python bench/fit_alarm_calibration.py [--trials 100] [--draws 8000]
        [--settings 19,exact,0.5 19,noisy,0.5 19,exact,0.2 50,exact,0.5] [--output FILE]

Writes ``bench/results/fit_alarm_calibration.md`` after each row.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from bench import independent
from bench.fit_coverage import CLAMP, NOISE_MM, PICKS, SEED, SEGMENTS, one_fit, share
from bench.model_truths import model_truths
from magcath_ros.model import fit_uncertainty as fu
from magcath_ros.model import load_catheter
from magcath_ros.model.fit_problem import picking_draws

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
FRESH_SEED = 99  # the fresh draws' seed (the test's own is fit_uncertainty._NULL_SEED)
CHUNK = 2000  # fresh draws per batch (memory)


class Recorder:
    """Wraps :func:`fit_uncertainty.covariances` to keep what the test saw."""

    def __init__(self) -> None:
        self.original = fu.covariances
        self.last = None

    def __call__(self, problem, x, J, r, warnings):
        c = self.original(problem, x, J, r, warnings)
        self.last = (problem, x, J, r, c)
        return c


def own_units(J, G, R, systematic, rss, sigma) -> tuple[np.ndarray, float]:
    """The null residuals (m, draws) each in units of its own noise estimate, and the data's
    sigma the same way: sigma_d^2 = (|res_d|^2 - |P r_sys|^2) / a, a = E|P R|^2 / sigma^2."""
    Psys = fu._project_off(J, G, systematic[:, None])[:, 0]
    s2 = float(Psys @ Psys)
    a = float(np.mean(np.sum(fu._project_off(J, G, R) ** 2, axis=0))) / sigma**2
    res = fu._project_off(J, G, R + systematic[:, None])
    own = np.sqrt(np.maximum(np.sum(res**2, axis=0) - s2, 1e-12 * s2 + 1e-300) / a)
    return res / own, float(np.sqrt(max(rss - s2, 1e-12 * s2 + 1e-300) / a))


def family_p(null: np.ndarray, data: np.ndarray, tested: np.ndarray) -> tuple[float, np.ndarray]:
    """The data's family-wise p-value among ``null`` (draws, k) and its per-statistic p-values."""
    nt, dt = null[:, tested], data[tested]
    p_data = np.mean(nt >= dt[None, :], axis=0)
    ranks = np.argsort(np.argsort(-nt, axis=0), axis=0) + 1  # 1 = largest
    p_null = ranks / len(nt)
    return float(np.mean(p_null.min(axis=1) <= p_data.min())), p_data


def examine(problem, x, J, r, c, draws: int) -> dict:
    """The fit's test against ``draws`` fresh draws of its own null (module docstring)."""
    n = J.shape[1]
    G, _ = fu.normal_inverse(J, problem.parameters.names, [])
    rows = problem.step_rows()
    rss = float(r @ r)
    sigma = c.sigma
    clean = problem.noise_free_picks(x)
    systematic = problem.systematic_residuals(x, clean)
    rng = np.random.default_rng([fu._NULL_SEED, fu.data_seed(problem)])
    unit_draws = [rng.standard_normal((fu._NULL_DRAWS, *p.shape)) for p in clean]
    maps = problem.pick_maps(clean)
    R = picking_draws(maps, [sigma * e for e in unit_draws])
    tested = ~c.undetermined
    sessions = fu.SessionAgreement(problem, J, R / sigma, tested)
    unit_noise = np.diag(c.noise) / sigma**2
    family = np.append(tested, True) if sessions.tested else tested
    stat = lambda units: fu.scatter_statistics(J, G, rows, units, unit_noise, sessions)  # noqa: E731
    own_null, own_sigma = own_units(J, G, R, systematic, rss, sigma)
    data = {"scaled": stat(r[:, None] / sigma)[0], "own": stat(r[:, None] / own_sigma)[0]}
    limits = {"scaled": fu.family_thresholds(stat(fu.null_units(J, G, R, systematic, rss, sigma)), data["scaled"],
                                             family),
              "own": fu.family_thresholds(stat(own_null), data["own"], family)}  # fmt: skip
    fresh = {"scaled": [], "own": []}
    rng = np.random.default_rng(FRESH_SEED)
    for start in range(0, draws, CHUNK):
        count = min(CHUNK, draws - start)
        Rf = picking_draws(maps, [sigma * rng.standard_normal((count, *p.shape)) for p in clean])
        fresh["scaled"].append(stat(fu.null_units(J, G, Rf, systematic, rss, sigma)))
        fresh["own"].append(stat(own_units(J, G, Rf, systematic, rss, sigma)[0]))
    out = {"names": [*problem.parameters.names, "sessions"][: len(family)], "tested": family}
    for key in ("scaled", "own"):
        null = np.vstack(fresh[key])
        p, per = family_p(null, data[key], family)
        out[key] = {
            "alarm": bool(np.any(data[key][family] > limits[key][family])),
            "oos": float(np.mean(np.any(null[:, family] > limits[key][family], axis=1))),
            "p": p, "per": per,
        }  # fmt: skip
    # The fit's own verdict on the parameters, for a check that this is the test it ran.
    out["same"] = bool(np.any(data["scaled"][:n][tested] > c.threshold[tested])) == bool(np.any(c.discrepant))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--draws", type=int, default=8000)
    parser.add_argument("--settings", nargs="+", default=["rod,19,exact,0.5", "rod,19,noisy,0.5", "rod,19,exact,0.2",
                                                          "rod,50,exact,0.5", "model54,19,exact,0.5"])  # fmt: skip
    parser.add_argument("--output", type=Path, default=RESULTS / "fit_alarm_calibration.md")
    args = parser.parse_args()
    catheter = load_catheter(independent.CONFIG)
    sources = {"rod": independent.truths(), "model54": None}
    recorder = Recorder()
    fu.covariances = recorder
    index = {(p, c, n): s for s, (p, c, n) in enumerate(itertools.product(PICKS, CLAMP, NOISE_MM))}
    lines = [
        f"{args.trials} trials per setting (the seeds of `bench/fit_coverage.py`, seed {SEED}: the same data and "
        f"verdicts); each fit's test against {args.draws} fresh draws of its own null (seed {FRESH_SEED}). "
        "'scaled': the draws scaled to the data's |r| (the test of `magcath fit`); 'own': each "
        "draw in units of its own noise estimate. Machine shared with other helpers (load average 6-8 on 2 cores).",
        "",
        "| source | picks | clamp | noise (mm) | scatter or session alarm, scaled "
        "| fresh draws the fit's thresholds flag, scaled (mean; 5 % if the 1000 draws were exact) "
        "| data's family p < 5 % in fresh draws, scaled "
        "| per statistic: data's p < 5 %, scaled | alarm, own | fresh draws flagged, own | data's family p < 5 %, "
        "own | data's family p, scaled: share below 10 % / 25 % / 50 % (uniform: 10/25/50) |",
        "|---|---:|---|---:|---:|---:|---:|---|---:|---:|---:|---|",
    ]
    start = time.perf_counter()
    for setting in args.settings:
        source, picks, clamp, noise = setting.split(",")
        if sources[source] is None:
            sources[source] = model_truths(catheter, 2 * SEGMENTS)  # our model at 2N: r_sys is exact
        truths = sources[source]
        picks, noisy, noise = int(picks), clamp == "noisy", float(noise)
        s = index[(picks, noisy, noise)]
        found = []
        for t in range(args.trials):
            sessions = independent.measure(truths, catheter.coil_names, picks=picks, noise=noise * 1e-3,
                                           noisy_clamp=noisy, seed=[SEED, s, t])  # fmt: skip
            one_fit(catheter, sessions)
            found.append(examine(*recorder.last, args.draws))
        k = len(found)
        names = found[0]["names"]
        tested = found[0]["tested"]
        per = np.array([f["scaled"]["per"] for f in found])
        short = [_short(m) for m, t in zip(names, tested, strict=True) if t]
        ps = np.array([f["scaled"]["p"] for f in found])
        shares = ", ".join(f"{m} {np.mean(per[:, j] < 0.05):.0%}" for j, m in enumerate(short))

        def rate(key: str, what: str, found=found, k=k) -> str:
            return share(sum(f[key][what] for f in found), k)

        lines.append(
            f"| {source} | {picks} | {clamp} | {noise:g} | {rate('scaled', 'alarm')} "
            f"| {np.mean([f['scaled']['oos'] for f in found]):.1%} "
            f"| {share(sum(f['scaled']['p'] < 0.05 for f in found), k)} | {shares} "
            f"| {rate('own', 'alarm')} | {np.mean([f['own']['oos'] for f in found]):.1%} "
            f"| {share(sum(f['own']['p'] < 0.05 for f in found), k)} "
            f"| {' / '.join(f'{np.mean(ps < q):.0%}' for q in (0.1, 0.25, 0.5))} |"
        )
        print(
            lines[-1],
            f"({time.perf_counter() - start:.0f} s; verdicts as the fit: {sum(f['same'] for f in found)}/{k})",
            flush=True,
        )
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.output}")


def _short(name: str) -> str:
    return name.replace("youngs_modulus", "E").replace("tip_force_", "F").replace("[ramp_", "").replace("]", "")


if __name__ == "__main__":
    main()
