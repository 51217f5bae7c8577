"""The sessions of :mod:`bench.independent` with their true shapes from our own model instead of the rod.

Data that the model describes by construction: where a check of the fit fires on these as
often as on the rod's, the check is at fault, not the rod's departure from the model
(``bench/fit_alarm_diagnosis.py``, ``bench/fit_alarm_calibration.py``, ``tests/test_fit_coverage.py``).
"""

from __future__ import annotations

import numpy as np

from bench import independent
from bench.synthetic import case_steps
from magcath_ros.model.fit_parameters import with_parameters
from magcath_ros.model.solver import DeflectionModel

FINE = 216  # segments of our model when it makes the data


class ModelShape:
    """A true shape from our model: positions at arc length, as the rod's solution gives them."""

    def __init__(self, arcs: np.ndarray, positions: np.ndarray) -> None:
        self.arcs, self.nodes = arcs, positions
        self.spec = type("Spec", (), {"length": float(arcs[-1])})()

    def positions(self, s: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(s, self.arcs, self.nodes[:, j]) for j in range(3)])


def model_truths(catheter, segments: int = FINE) -> dict:
    """The rod's sessions with their true shapes from our model at ``segments``."""
    out = {}
    for name, case in independent.SESSIONS.items():
        force = independent.TIP_FORCES[name]
        model = DeflectionModel(with_parameters(catheter, independent.YOUNGS_MODULUS, force), segments, "midpoint")
        shapes, last = [], None
        for currents in case_steps(case):
            c = np.array([currents.get(n, 0.0) for n in catheter.coil_names])
            sol = model.solve(c, np.asarray(independent.FIELD_T), initial=last, enforce_limits=False)
            if not sol.converged:
                raise RuntimeError(f"{name}: our model did not converge: {sol.message}")
            last = sol
            shapes.append(independent.TrueStep(currents, ModelShape(model.arc_lengths, sol.positions)))
        out[name] = shapes
    return out
