"""Why the closed loop's void target loses the moving catheter: a fold in the twist.

``bench/closed_loop_dynamic.py`` has one void target in its sweep (target 8, seed 11): a
Newmark step of the moving as-built catheter (N = 27) fails 0.52 s after the target is
set, at every controller, also halved four times. This reproduces it without the loop:
the catheter at rest in its equilibrium under the currents delivered 0.2 s before the
failure (``FROM``), then a step to those delivered at the failure (``TO``), as the
amplifiers' ramp brings them there (field (-3, 0, 0) T).

It reports:

- **the statics**: whether ``DeflectionModel.solve`` finds a stable equilibrium under each
  of the two, and the lowest eigenvalue of M^-1 K (K the tangent stiffness of
  ``CatheterDynamics.matrices`` at the ``FROM`` equilibrium, under each load): a negative
  one means the shape the catheter is in cannot hold under the new load. Its mode's
  largest entry names the segment and the angle (0, 1 bending, 2 twist), and
  sqrt(-lambda) is the rate (1/s) at which the motion leaves that shape;
- **the dynamics**: the step from rest at ``FROM`` to ``TO``, simulated for 1 s at the
  loop's 10 ms step, with the failed step halved 4 (the default), 6, 8 and 10 times:
  whether it converged, when it failed, the largest twist rate it reached.

Writes ``bench/results/dynamics_twist_fold.md``. About a minute::

    PYTHONPATH=. python bench/dynamics_twist_fold.py
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from bench.closed_loop import AS_BUILT, FIELD, ROOT
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.dynamics import CatheterDynamics

RESULTS = ROOT / "bench" / "results"
SEGMENTS = 27
DT = 0.01  # s: the loop's step of the moving catheter
#: A (coil order of the as-built YAML): delivered at 42.31 s and at 42.51 s of the sweep's
#: run (the step to 42.52 s failed), read from that run.
FROM = (0.034286977224411104, 0.02827016227107568, 0.005823615580401663, -0.00896057270042971,
        0.09181477257142141, 0.05852299800866786)  # fmt: skip
TO = (-7.704925465956778e-05, 0.060223901098387385, -0.04695961889395666, -0.07241975732769193,
      0.10805256797572652, -0.010487790965355445)  # fmt: skip
ANGLES = ("bending x", "bending y", "twist")


def softest(dynamics: CatheterDynamics, angles: np.ndarray, currents: tuple[float, ...]) -> tuple[float, int, int]:
    """The lowest eigenvalue of M^-1 K at ``angles`` under ``currents``, and its mode's
    largest entry: (lambda, segment, angle index)."""
    K, _, M = dynamics.matrices(angles, dynamics.loads(currents, FIELD))
    values, vectors = np.linalg.eig(np.linalg.solve(M, K))
    k = int(np.argmin(values.real))
    mode = np.abs(vectors[:, k].real).reshape(-1, 3)
    segment, angle = np.unravel_index(int(np.argmax(mode)), mode.shape)
    return float(values[k].real), int(segment), int(angle)


def main() -> None:
    model = DeflectionModel(load_catheter(AS_BUILT), SEGMENTS)
    names = model.coil_names
    load_before = os.getloadavg()[0]
    start = model.solve(FROM, FIELD)
    end = model.solve(TO, FIELD)
    dynamics = CatheterDynamics(model)
    statics = []
    for label, currents in (("FROM", FROM), ("TO", TO)):
        value, segment, angle = softest(dynamics, start.angles, currents)
        rate = f"{np.sqrt(-value):.0f}" if value < 0.0 else "- (stable)"
        statics.append(f"| {label} | {value:.4g} | {segment} ({ANGLES[angle]}) | {rate} |")
    runs = []
    for halvings in (4, 6, 8, 10):
        moving = CatheterDynamics(model, max_halvings=halvings)
        clock = time.process_time()
        trajectory = moving.simulate(moving.rest(FROM, FIELD), TO, FIELD, 1.0, DT)
        cpu = time.process_time() - clock
        twist = max(float(np.abs(s.q_dot[:, 2]).max()) for s in trajectory.states)
        ended = "reached 1 s" if trajectory.converged else f"failed at {trajectory.states[-1].t:.3f} s"
        runs.append(
            f"| {halvings} ({DT / 2**halvings * 1e6:.0f} us) | {'yes' if trajectory.converged else 'NO'} | {ended} "
            f"| {twist:.1f} | {cpu:.2f} |"
        )
    lines = [
        "# The void target of the closed loop on the moving catheter: a fold in the twist",
        "",
        "Command: `PYTHONPATH=. python bench/dynamics_twist_fold.py`",
        "",
        f"The as-built catheter at N = {SEGMENTS}, field {list(FIELD)} T. Currents (A, {', '.join(names)}): "
        f"FROM {np.round(FROM, 4).tolist()}, TO {np.round(TO, 4).tolist()} (the module docstring says where "
        f"they come from). {platform.machine()}, {os.cpu_count()} cores, load average (1 min) {load_before:.1f} "
        f"at the start and {os.getloadavg()[0]:.1f} at the end.",
        "",
        "## The statics",
        "",
        f"`DeflectionModel.solve`: FROM converged {start.converged}, stable {start.stable}; TO converged "
        f"{end.converged}, stable {end.stable}.",
        "",
        "| load | lowest eigenvalue of M^-1 K at FROM's equilibrium (1/s^2) | its mode's largest entry: segment "
        "(angle) | rate it leaves the shape (1/s) |",
        "|---|---:|---|---:|",
        *statics,
        "",
        "## The dynamics: from rest at FROM, a step to TO",
        "",
        "| failed steps halved (smallest step) | converged | ended | largest twist rate (rad/s) | CPU (s) |",
        "|---|---|---|---:|---:|",
        *runs,
        "",
    ]
    text = "\n".join(lines)
    print(text)
    (RESULTS / "dynamics_twist_fold.md").write_text(text)


if __name__ == "__main__":
    main()
