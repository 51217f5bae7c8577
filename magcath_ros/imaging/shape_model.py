"""The tracker's shape model: the nominal deflection model with a few free parameters.

The catheter in the scanner differs from its nominal description; the tracker fits
parameters that absorb most of that (SI units, base frame):

* ``log_stiffness``: ln(E / E_nominal), which scales the bending and torsion stiffness
  of every segment (G = E / (2 (1 + nu)) scales with E);
* ``force_x``, ``force_y``: a rest-shape tip force (N, base frame) added to the nominal
  ``tip_force``: the paper's "virtual force" for a tube that is not straight at rest;
* one ``set_offset`` per coil set (m along the centreline): where the set's void sits
  against the nominal set's middle (hand-wound sets are placed by hand). It moves the
  void the model predicts, not the set's torque in the model.

A parameter vector is solved as the nominal :class:`~magcath_ros.model.DeflectionModel`
with its rod's stiffness and tip force replaced (the same discretisation, coils, weights
and solver), warm-started from the last solution.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from magcath_ros.model import DeflectionModel, Solution
from magcath_ros.model.continuation import LoadPath

NAMES = ("log_stiffness", "force_x", "force_y")  # the parameters the model is solved with


@dataclass(frozen=True)
class Prior:
    """The parameters' prior: independent normals about zero, with these standard
    deviations (1, N, N). ASSUMPTION: E within about 20 % of the nominal (silicone batches
    and temperature), a rest force of the order of the prototype's 0.3 mN, a coil set
    placed within a few mm of its nominal place."""

    log_stiffness: float = 0.2
    force: float = 5e-4  # N, per axis
    set_offset: float = 3e-3  # m

    def sigma(self, sets: int) -> np.ndarray:
        """The standard deviations of (log_stiffness, force_x, force_y, one offset per set)."""
        return np.array([self.log_stiffness, self.force, self.force] + [self.set_offset] * sets)


class ParametricShape:
    """The nominal ``model`` under a parameter vector (see the module docstring)."""

    def __init__(self, model: DeflectionModel) -> None:
        self.model = model
        self._stiffness = np.asarray(model.rod.stiffness, dtype=float).copy()
        self._tip_force = np.asarray(model.rod.tip_force, dtype=float).copy()
        catheter = model.catheter
        arcs = np.asarray(model.arc_lengths, dtype=float)
        self.arc_lengths = arcs
        #: Arc length (m) of each coil set's middle, clamp to tip (the set's void's centre).
        self.set_middles = np.array([s.position - s.length / 2.0 for s in catheter.coil_sets])
        self.set_names = tuple(s.name for s in catheter.coil_sets)
        self._set_coils = []
        index = 0
        for s in catheter.coil_sets:
            self._set_coils.append(slice(index, index + len(s.coils)))
            index += len(s.coils)
        #: m^2 per coil: the coils' moment per ampere magnitude (N A).
        self.moment_per_ampere = np.array([float(np.linalg.norm(c.moment_per_ampere)) for c in catheter.coils])

    def variant(self, theta: Sequence[float] | np.ndarray) -> DeflectionModel:
        """The nominal model with ``theta`` = (log_stiffness, force_x, force_y, ...) applied."""
        a, fx, fy = (float(v) for v in theta[:3])
        other = copy.copy(self.model)
        tip_force = self._tip_force + np.array([fx, fy, 0.0])
        other.rod = self.model.rod._replace(stiffness=self._stiffness * math.exp(a), tip_force=tip_force)
        other.path = LoadPath(other.rod, self.model.rtol, self.model.path.stable_sign)
        return other

    def solve(self, theta: np.ndarray, currents: np.ndarray, field: np.ndarray, initial: Solution | None) -> Solution:
        """The equilibrium under ``theta``, ``currents`` (A, the model's order) and ``field`` (T)."""
        return self.variant(theta).solve(currents, field, initial=initial, enforce_limits=False)

    def set_moments(self, currents: np.ndarray) -> np.ndarray:
        """Each coil set's total moment magnitude bound (A m^2): the sum of its coils' |N I A|."""
        m = self.moment_per_ampere * np.abs(np.asarray(currents, dtype=float))
        return np.array([float(m[s].sum()) for s in self._set_coils])


def points_at_arcs(arc_lengths: np.ndarray, positions: np.ndarray, arcs: np.ndarray) -> np.ndarray:
    """Centreline points (K, 3) at arc lengths ``arcs`` (m), linear between the nodes."""
    return np.stack([np.interp(arcs, arc_lengths, positions[:, a]) for a in range(3)], axis=-1)
