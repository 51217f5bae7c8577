"""Same results before and after a change to the model's kernels (issue 17): a broad set of
scenes solved by two trees, compared.

The scenes: nine catheters (the prototype with sections, with and without gravity; point
sets, with and without gravity; tip loads with tilted gravity; rest curvature with stiffer
and softer sections; a soft tube under compression; an exactly axial compression beyond
buckling; the catheter standing up), N = 2, 5, 27, 200 (where the split allows), both
schemes, and 15 load cases (bench/accuracy_vs_time.py's eight CASES in (-3, 0, 0) T, three
random ones in random fields, coils anti-aligned with the field, exactly and tilted by
1e-6, and zero): each solved cold, at 95 % of the currents, and warm from there to the full
currents; and the tip Jacobian of the cold solution for N <= 27.

Reported: how many solves are bit-identical, the largest position difference over L, in
the scenes where no solve buckled off a straight state and in those where one did (there
the unstable mode can be degenerate, a pair for both bending planes, and its choice in the
pair is arbitrary; such shapes are compared by (distance from the clamp axis, z) per node,
which turns about that axis and mirrors keep). Writes ``bench/results/same_results.md``.

    PYTHONPATH=. python bench/same_results.py --before /tmp/before
    PYTHONPATH=. python bench/same_results.py --compare before.pkl after.pkl   # saved runs
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench.accuracy_vs_time import CASES

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"

# Runs inside one tree (PYTHONPATH = that tree): pickles {scene: (results, L)} to argv[1]; argv[2] the
# catheter, argv[3] the load cases (JSON).
PROGRAM = r"""
import copy, json, pickle, sys
import numpy as np
from magcath_ros.model import DeflectionModel, load_catheter, catheter_from_dict
from magcath_ros.model.catheter import catheter_to_dict

base = catheter_to_dict(load_catheter(sys.argv[2]))
CASES = json.loads(sys.argv[3])  # bench/accuracy_vs_time.py's eight cases, from the caller

def variant(**changes):
    d = copy.deepcopy(base)
    for path, value in changes.items():
        keys = path.split("__")
        node = d
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        node[keys[-1]] = value
    return d

points = variant(coil_sets__0__length=0.0, coil_sets__1__length=0.0)
catheters = {
    "sections": base,
    "sections, no gravity": variant(environment__gravity=[0.0, 0.0, 0.0]),
    "point sets": points,
    "point sets, no gravity": copy.deepcopy(points) | {"environment": {"fluid_density": 1000.0, "gravity": [0.0] * 3}},
    "tip loads, tilted gravity": variant(external_loads__tip_force=[1e-3, 2e-4, -1e-4],
                                         external_loads__tip_moment=[1e-5, 0.0, -2e-5],
                                         environment__gravity=[3.0, -4.0, 8.0]),
    "rest curvature, stiff sections": variant(catheter__rest_curvature=[5.0, -2.0, 0.5],
                                              coil_sets__0__stiffness_factor=3.0,
                                              coil_sets__1__stiffness_factor=0.5),
    "soft, compressed (buckles)": variant(catheter__youngs_modulus=4e6, external_loads__tip_force=[1e-6, 0.0, -0.05]),
    "compressed exactly (symmetric buckling)": variant(external_loads__tip_force=[0.0, 0.0, -1.0],
                                                       environment__gravity=[0.0, 0.0, 0.0]),
    "hanging upwards": variant(environment__gravity=[0.0, 0.0, -9.81]),
}
rng = np.random.default_rng(17)
loads = [(name, c, (-3.0, 0.0, 0.0)) for name, c in CASES.items()]
for i in range(3):
    loads.append((f"random {i}", rng.uniform(-0.2, 0.2, 6), tuple(rng.normal(scale=3.0, size=3))))
loads.append(("anti-aligned axial", {"distal_axial": 0.2}, (0.0, 0.0, -3.0)))
loads.append(("anti-aligned, tilted 1e-6", {"distal_axial": 0.2}, (3e-6 * 0.6, -3e-6 * 0.8, -3.0)))
loads.append(("anti-aligned side", {"distal_side_x": 0.2}, (-3.0, 0.0, 0.0)))
loads.append(("zero", np.zeros(6), (0.0, 0.0, 0.0)))
out = {}
for cname, desc in catheters.items():
    cat = catheter_from_dict(desc)
    for n in (2, 5, 27, 200):
        for scheme in ("midpoint", "paper"):
            try:
                model = DeflectionModel(cat, n, scheme)
            except ValueError:
                continue  # fewer segments than the sections allow
            for lname, c, f in loads:
                cv = c if isinstance(c, np.ndarray) else model.currents_vector(c)
                cold = model.solve(cv, f)
                part = model.solve(0.95 * cv, f)
                warm = model.solve(cv, f, initial=part)
                rec = {tag: (s.positions.copy(), s.converged, s.stable, s.iterations, s.message)
                       for tag, s in (("cold", cold), ("95%", part), ("warm", warm))}
                if n <= 27 and cold.converged:
                    rec["tip_jacobian"] = model.tip_jacobian(cold)
                out[(cname, n, scheme, lname)] = (rec, float(model.arc_lengths[-1]))
pickle.dump(out, open(sys.argv[1], "wb"))
"""
TAGS = ("cold", "95%", "warm")


def solve_in(tree: Path, config: Path, out: Path) -> None:
    """Run the scene program in ``tree``, without the ROS wheels' bootstrap variables (it imports no ROS)."""
    bootstrap = ("PYTHONPATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH")
    env = {k: v for k, v in os.environ.items() if k not in bootstrap}
    subprocess.run([sys.executable, "-c", PROGRAM, str(out), str(config), json.dumps(CASES)], cwd=tree,
                   env={**env, "PYTHONPATH": str(tree)}, check=True, timeout=7200)  # fmt: skip


def _axial(p: np.ndarray) -> np.ndarray:
    """(distance from the clamp axis, z) per node: unchanged by turns about z and mirrors."""
    return np.c_[np.hypot(p[:, 0], p[:, 1]), p[:, 2]]


def compare(before: dict, after: dict) -> list[str]:
    assert before.keys() == after.keys(), "the two runs solved different scenes"
    clean, buckled, shape, jacobians, flags = [], [], [], [], 0
    for key in before:
        (ra, length), (rb, _) = before[key], after[key]
        event = any("buckled" in r[t][4] for r in (ra, rb) for t in TAGS)
        for tag in TAGS:
            d = float(np.abs(ra[tag][0] - rb[tag][0]).max()) / length
            (buckled if event else clean).append(d)
            if event:
                shape.append(float(np.abs(_axial(ra[tag][0]) - _axial(rb[tag][0])).max()) / length)
                flags += ra[tag][1:3] != rb[tag][1:3]
            else:
                flags += ra[tag][1:] != rb[tag][1:]
        if not event and "tip_jacobian" in ra:
            jacobians.append(float(np.abs(ra["tip_jacobian"] - rb["tip_jacobian"]).max()))
    c, b = np.array(clean), np.array(buckled)
    return [
        f"{len(before)} scenes, {len(c) + len(b)} solves.",
        "",
        "| solves | count | bit-identical | largest difference / L |",
        "|---|---:|---:|---:|",
        f"| no buckling event: positions | {len(c)} | {(c == 0).sum()} | {c.max():.3g} |",
        f"| no buckling event: tip Jacobians (N <= 27) | {len(jacobians)} | {sum(j == 0 for j in jacobians)} "
        f"| {max(jacobians):.3g} (absolute) |",
        f"| a buckling event: positions | {len(b)} | {(b == 0).sum()} | {b.max():.3g} |",
        f"| a buckling event: (r, z) per node | {len(b)} | {sum(s == 0 for s in shape)} | {max(shape):.3g} |",
        "",
        f"Flags that differ (converged, stable; outside buckling events also iterations and message): {flags}.",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, help="a checkout of the earlier tree")
    parser.add_argument("--compare", type=Path, nargs=2, metavar=("BEFORE", "AFTER"), help="saved runs instead")
    args = parser.parse_args()
    if args.compare:
        paths = args.compare
        title = f"Saved runs {paths[0]} (before) and {paths[1]} (after)."
    else:
        config = args.before / "msg_config" / "prototype.yaml"
        tmp = Path(tempfile.mkdtemp())
        paths = [tmp / "before.pkl", tmp / "after.pkl"]
        for tree, path in zip((args.before.resolve(), ROOT), paths, strict=True):
            solve_in(tree, config, path)
        revision = subprocess.run(["git", "-C", str(args.before), "rev-parse", "--short", "HEAD"],
                                  capture_output=True, text=True).stdout.strip()  # fmt: skip
        title = f"Before: {args.before} ({revision}); after: this tree; the before tree's prototype for both."
    before, after = (pickle.loads(p.read_bytes()) for p in paths)
    text = "\n".join([title, "", *compare(before, after)])
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "same_results.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
