"""The tracker's shape model: the nominal deflection model with a few free parameters.

The catheter in the scanner differs from its nominal description; the tracker fits
parameters that absorb most of that (SI units, base frame):

* ``log_stiffness``: ln(E / E_nominal), which scales the bending and torsion stiffness
  of every segment (G = E / (2 (1 + nu)) scales with E);
* ``force_x``, ``force_y``: a rest-shape tip force (N, base frame) added to the nominal
  ``tip_force``: the paper's "virtual force" for a tube that is not straight at rest;
* one ``set_offset`` per coil set (m along the centreline): where the set sits against
  its nominal place (hand-wound sets are placed by hand). It moves the whole set: its
  torque and weight in the model (spread over the segments it now covers, the nodes
  staying where they are) and the void the model predicts. The torque and weight are kept
  on the tube, between the clamp and the tip; the void is not: held at the tip too, a
  distal set's offset past it moved nothing, and a fit that stepped there had no gradient
  to come back (tried: with two slices on truths from the prior at 100 mA, the in-plane
  95 % region held the truth 68 % of the time instead of 96 %; a scratch run, not in a
  results file). A point set (length 0) has to sit on a node, so its offset moves its
  void only; a set's stiffening (``stiffness_factor``) stays at its nominal place
  (:func:`~magcath_ros.model.discretisation.segment_stiffness` gives a segment the factor
  whole, so the shape would jump with the offset).

A parameter vector is solved as the nominal :class:`~magcath_ros.model.DeflectionModel`
with its rod's stiffness, tip force and coil loads replaced (the same discretisation,
coils and solver), warm-started from the last solution.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from magcath_ros.model import DeflectionModel, Solution
from magcath_ros.model.continuation import LoadPath
from magcath_ros.model.discretisation import section_loads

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
        self._tube_length = catheter.tube.length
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
        layout = model.layout
        self._gravity = np.asarray(catheter.gravity, dtype=float)
        #: The coil sections (length > 0), which an offset moves: (index, its coils' columns, the set).
        self._sections = [(j, self._set_coils[j], s) for j, s in enumerate(catheter.coil_sets) if s.length > 0.0]
        #: The segments' weight less the sections' (the tube's own, N): a moved section adds its own.
        self._unmoved_weight = layout.segment_weight - sum(
            (section_loads(s, s.position, arcs, self._gravity)[1] for _, _, s in self._sections),
            np.zeros_like(layout.segment_weight),
        )
        self._loads: tuple[tuple[float, ...], np.ndarray, np.ndarray] | None = None  # the last offsets' loads
        #: m^2 per coil: the coils' moment per ampere magnitude (N A).
        self.moment_per_ampere = np.array([float(np.linalg.norm(c.moment_per_ampere)) for c in catheter.coils])

    def variant(self, theta: Sequence[float] | np.ndarray) -> DeflectionModel:
        """The nominal model with ``theta`` = (log_stiffness, force_x, force_y, one set
        offset per set) applied; missing offsets are zero."""
        a, fx, fy = (float(v) for v in theta[:3])
        other = copy.copy(self.model)
        tip_force = self._tip_force + np.array([fx, fy, 0.0])
        rod = self.model.rod._replace(stiffness=self._stiffness * math.exp(a), tip_force=tip_force)
        offsets = tuple(float(v) for v in theta[3:])
        if any(offsets) and self._sections:
            moment, weight = self._moved_sections(offsets)
            rod = rod._replace(segment_moment_per_ampere=moment, segment_weight=weight)
        other.rod = rod
        other.path = LoadPath(other.rod, self.model.rtol, self.model.path.stable_sign)
        return other

    def _moved_sections(self, offsets: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The segments' coil moments per ampere (N, 3, coils) and weights (N, 3) with each
        coil section moved by its set's offset (m) along the tube, kept between the clamp and
        the tip, on the nominal nodes (:func:`~magcath_ros.model.discretisation.section_loads`,
        as the model's own layout spreads them). The last offsets' loads are kept: a fit's
        Jacobian solves several parameter vectors with the same offsets."""
        if self._loads is not None and self._loads[0] == offsets:
            return self._loads[1], self._loads[2]
        moment = self.model.layout.segment_moment_per_ampere.copy()
        weight = self._unmoved_weight.copy()
        for j, columns, s in self._sections:
            position = min(self._tube_length, max(s.length, s.position + offsets[j]))
            set_moment, set_weight = section_loads(s, position, self.arc_lengths, self._gravity)
            moment[:, :, columns] = set_moment
            weight += set_weight
        self._loads = (offsets, moment, weight)
        return moment, weight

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
