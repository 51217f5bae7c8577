"""Why the closed loop's void target lost the moving catheter (a fold in the twist), and
what the tube's internal damping changes.

``bench/closed_loop_dynamic.py`` had one void target in its sweep (target 8, seed 11): a
Newmark step of the moving as-built catheter (N = 27), elastic then, failed 0.52 s after
the target was set, at every controller, also halved four times. This reproduces it without the loop:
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
  loop's 10 ms step: with a perfectly elastic tube (retardation time 0, as the model was
  before it had the tube's internal damping) and the failed step halved 4 (the default),
  6, 8 and 10 times; then with the default halving and the tube's Kelvin-Voigt damping
  (``catheter.retardation_time``) at 2 ms, the prototype's 6 ms and 12 ms: whether it
  converged, when it failed, the largest twist rate it reached.

Writes ``bench/results/dynamics_twist_fold.md``. A few minutes::

    PYTHONPATH=. python bench/dynamics_twist_fold.py
"""

from __future__ import annotations

import dataclasses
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
#: (retardation time (s), None for the YAML's; failed steps halved) of each run.
RUNS = ((0.0, 4), (0.0, 6), (0.0, 8), (0.0, 10), (2e-3, 4), (None, 4), (12e-3, 4))


def softest(dynamics: CatheterDynamics, angles: np.ndarray, currents: tuple[float, ...]) -> tuple[float, int, int]:
    """The lowest eigenvalue of M^-1 K at ``angles`` under ``currents``, and its mode's
    largest entry: (lambda, segment, angle index)."""
    K, _, M = dynamics.matrices(angles, dynamics.loads(currents, FIELD))
    values, vectors = np.linalg.eig(np.linalg.solve(M, K))
    k = int(np.argmin(values.real))
    mode = np.abs(vectors[:, k].real).reshape(-1, 3)
    segment, angle = np.unravel_index(int(np.argmax(mode)), mode.shape)
    return float(values[k].real), int(segment), int(angle)


def with_retardation(model: DeflectionModel, tau: float | None) -> DeflectionModel:
    """``model``'s catheter with the tube's retardation time ``tau`` (s; None keeps the YAML's)."""
    if tau is None:
        return model
    catheter = model.catheter
    tube = dataclasses.replace(catheter.tube, retardation_time=tau)
    return DeflectionModel(dataclasses.replace(catheter, tube=tube), model.segments)


def main() -> None:
    model = DeflectionModel(load_catheter(AS_BUILT), SEGMENTS)
    default_tau = model.catheter.tube.retardation_time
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
    first = {
        tau: CatheterDynamics(with_retardation(model, tau)).modes(TO, FIELD, count=1, shapes=False)
        for tau in (0.0, None)
    }
    runs = []
    for tau, halvings in RUNS:
        moving = CatheterDynamics(with_retardation(model, tau), max_halvings=halvings)
        clock = time.process_time()
        trajectory = moving.simulate(moving.rest(FROM, FIELD), TO, FIELD, 1.0, DT)
        cpu = time.process_time() - clock
        twist = max(float(np.abs(s.q_dot[:, 2]).max()) for s in trajectory.states)
        ended = "reached 1 s" if trajectory.converged else f"failed at {trajectory.states[-1].t:.3f} s"
        damping = "0 (elastic)" if tau == 0.0 else f"{1e3 * (default_tau if tau is None else tau):g}"
        damping += " (the YAML's)" if tau is None else ""
        runs.append(
            f"| {damping} | {halvings} ({DT / 2**halvings * 1e6:.0f} us) | {'yes' if trajectory.converged else 'NO'} "
            f"| {ended} | {twist:.1f} | {cpu:.2f} |"
        )
    lines = [
        "# The void target of the closed loop on the moving catheter: a fold in the twist, and internal damping",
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
        f"The first mode at TO's equilibrium: {first[None].frequencies[0]:.3f} Hz, damping ratio "
        f"{first[0.0].damping_ratios[0]:.4f} with an elastic tube, {first[None].damping_ratios[0]:.4f} with the "
        f"YAML's retardation time ({1e3 * default_tau:g} ms).",
        "",
        "| tube's retardation time (ms) | failed steps halved (smallest step) | converged | ended "
        "| largest twist rate (rad/s) | CPU (s) |",
        "|---|---|---|---|---:|---:|",
        *runs,
        "",
    ]
    text = "\n".join(lines)
    print(text)
    (RESULTS / "dynamics_twist_fold.md").write_text(text)


if __name__ == "__main__":
    main()
