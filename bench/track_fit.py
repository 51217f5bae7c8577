"""The sample session with images, tracked and fitted: ``magcath track`` then ``magcath fit`` (issue 20's calibration).

``bags/images_case_1a.mcap`` holds the simulated scanner's coronal images of the as-built
catheter (truth in ``bags/images_case_1a_truth.yaml``: E = 12.18 MPa, a 0.3 mN rest
force) and no measured shape. This runs ``magcath track`` on it, compares each tracked
tip with the simulator's ``catheter/true_tip`` (in the coronal plane and out of it), then
``magcath fit --fit modulus,forces`` on the tracked session, starting from the as-built
catheter with the nominal modulus (10.15 MPa) and no rest force, and writes
``bench/results/track_fit.md``: the fitted modulus and force against the truth, and the
fit's exit code (3 when its residual check warns: the tracked shapes are the tracker's
model shapes, smoother than any picking noise, so the check finds the noise it expects
missing). The issue's target: E within 2 %.

    PYTHONPATH=. python bench/track_fit.py [--out-dir bench/results]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from magcath_ros.bag.mcap_io import SessionReader, deserialize  # noqa: E402
from magcath_ros.model import load_catheter  # noqa: E402
from magcath_ros.model.catheter import catheter_to_dict  # noqa: E402
from magcath_ros.nodes.conversions import pose_arrays, stamp_ns  # noqa: E402

SESSION = ROOT / "bags" / "images_case_1a.mcap"
TRUTH = ROOT / "bags" / "images_case_1a_truth.yaml"


def _magcath(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "magcath_ros.cli", *args], cwd=ROOT, capture_output=True, text=True)


def _tips(path: Path, topic: str) -> dict[int, np.ndarray]:
    return {
        stamp_ns(m.header.stamp): pose_arrays(m)[0][0] for m in map(deserialize, SessionReader(path).messages([topic]))
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=ROOT / "bench" / "results")
    args = parser.parse_args()
    truth = yaml.safe_load(TRUTH.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        tracked = Path(tmp) / "tracked.mcap"
        run = _magcath("track", str(SESSION), "-o", str(tracked))
        if run.returncode != 0:
            raise SystemExit(f"magcath track exited {run.returncode}: {run.stdout}{run.stderr}")
        true_tips, measured = _tips(SESSION, "/catheter/true_tip"), _tips(tracked, "/catheter/measured_tip")
        errors = np.array([measured[t] - true_tips[t] for t in sorted(true_tips)])
        as_built = load_catheter(ROOT / truth["catheter_file"])
        nominal = load_catheter(ROOT / "msg_config" / "prototype.yaml")
        tube = dataclasses.replace(as_built.tube, youngs_modulus=nominal.tube.youngs_modulus)
        start = dataclasses.replace(as_built, tip_force=(0.0, 0.0, 0.0), tube=tube)
        config = Path(tmp) / "start.yaml"
        config.write_text(yaml.safe_dump(catheter_to_dict(start), sort_keys=False))
        fitted, steps = Path(tmp) / "fitted.yaml", str(len(truth["steps"]) - 1)
        fit = _magcath("fit", str(tracked), "--config", str(config), "--steps", steps, "-o", str(fitted), "--quiet")
        if fit.returncode not in (0, 3):
            raise SystemExit(f"magcath fit exited {fit.returncode}: {fit.stdout}{fit.stderr}")
        modulus = yaml.safe_load(fitted.read_text())["catheter"]["youngs_modulus"]
    force_line = next((line for line in fit.stdout.splitlines() if line.startswith("tip_force_x")), "")
    in_plane, out_of_plane = np.hypot(errors[:, 0], errors[:, 2]), np.abs(errors[:, 1])
    relative = modulus / truth["youngs_modulus"] - 1.0
    met = "met" if abs(relative) <= 0.02 else "NOT met"
    lines = [
        f"## The sample session tracked and fitted: {SESSION.relative_to(ROOT)}, {len(errors)} images",
        "",
        "| | value |",
        "|---|---|",
        f"| tracked tip against the truth, in the coronal plane: median / max (mm) "
        f"| {1e3 * np.median(in_plane):.2f} / {1e3 * in_plane.max():.2f} |",
        f"| out of the plane (y): median / max (mm) "
        f"| {1e3 * np.median(out_of_plane):.2f} / {1e3 * out_of_plane.max():.2f} |",
        f"| fitted Young's modulus (MPa), from the nominal {nominal.tube.youngs_modulus / 1e6:.2f} "
        f"| {modulus / 1e6:.3f} (truth {truth['youngs_modulus'] / 1e6:.2f}: {100 * relative:+.2f} %; "
        f"target 2 %: {met}) |",
        f"| fitted rest force x (mN) | {force_line.split()[1] if force_line else '?'} "
        f"(truth {1e3 * truth['tip_force'][0]:.2f}) |",
        f"| fit exit code | {fit.returncode} ({'a residual-check warning' if fit.returncode == 3 else 'sound'}) |",
        "",
        f"Load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (a shared machine; no timing is quoted).",
    ]
    text = "\n".join(lines) + "\n"
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "track_fit.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
