"""Small-amplitude modal analysis of the hanging catheter: an independent finite-element reference.

This module does not use the package's model (``magcath_ros.model.dynamics`` or the deflection
solver). It reads only the catheter's *data* through the package's YAML loader
(:func:`magcath_ros.model.catheter.load_catheter`) and builds its own beam.

Model (SI units throughout)
---------------------------
An Euler-Bernoulli beam clamped at s = 0 and free at s = L, straight along the base z axis, with
small lateral deflection w(s, t) in one plane (the tube is axisymmetric, so both planes have the
same frequencies). Kinetic and potential energy::

    T = 1/2 int m(s) w_t^2 ds + 1/2 sum_i M_i w_t(s_i)^2
    V = 1/2 int EI(s) w_ss^2 ds + 1/2 int N(s) w_s^2 ds

* m(s), kg/m: the tube wall, plus (in water) the lumen's water and ``Ca`` times the displaced
  water of the outer diameter (added mass); a coil set of mass M over [s_i - ell, s_i] adds
  M / ell there (``sets="spread"``, as the package's model spreads a set's weight and torque), or
  a point mass M at the set's centre (``sets="lumped"``) or at its distal end (``sets="end"``).
  No rotary inertia (Euler-Bernoulli).
* EI(s), N m^2: the tube's, times a set's ``stiffness_factor`` on its section.
* N(s), N: the axial tension of the weight hanging below s (geometric stiffness), when gravity
  points along +z (the catheter hangs from the clamp): the tube's weight net of buoyancy,
  (rho - rho_fluid) A_wall g, and the sets' weight M g without buoyancy, as ``catheter.py``
  states for the deflection model. Gravity across the catheter would bend it at rest: not
  handled here (``ValueError``).

Discretisation: cubic Hermite elements (w, w_s at each node) with the consistent mass matrix;
the geometric stiffness integrates the piecewise-linear tension by 3-point Gauss quadrature
(exact for it). The mesh has nodes at every set boundary and point mass. The clamp removes
w(0) and w_s(0); ``scipy.linalg.eigh`` solves K x = omega^2 M x. The frequencies converge as h^4,
and roundoff grows as h^-4 (K ~ EI / h^3 against M ~ m h): a few tens of elements are the best;
hundreds lose digits.

Closed forms for checking: :func:`cantilever_beta_l` (1 + cos cosh = 0) and
:func:`tip_mass_beta_l` (the cantilever with a tip point mass).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.linalg import eigh
from scipy.optimize import brentq

from magcath_ros.model.catheter import Catheter, load_catheter

__all__ = [
    "Beam",
    "LineMass",
    "Modes",
    "PointMass",
    "beam_from_catheter",
    "cantilever_beta_l",
    "catheter_frequencies",
    "modal_analysis",
    "tip_mass_beta_l",
]

SET_MASS_PLACEMENTS = ("spread", "lumped", "end")


@dataclass(frozen=True)
class PointMass:
    """A point mass ``mass`` (kg) at arc length ``position`` (m), weighing ``weight`` (N, along +z)."""

    position: float
    mass: float
    weight: float = 0.0


@dataclass(frozen=True)
class LineMass:
    """Extra line mass on [start, end] (m): ``mass`` kg in all, ``weight`` N in all (along +z),
    and the bending stiffness there times ``stiffness_factor``."""

    start: float
    end: float
    mass: float
    weight: float = 0.0
    stiffness_factor: float = 1.0


@dataclass(frozen=True)
class Beam:
    """A straight cantilever along +z: length (m), EI (N m^2), mass per length (kg/m), axial
    weight per length (N/m along +z, the source of tension), and extra masses."""

    length: float
    bending_stiffness: float
    mass_per_length: float
    weight_per_length: float = 0.0
    point_masses: tuple[PointMass, ...] = ()
    line_masses: tuple[LineMass, ...] = ()


@dataclass(frozen=True)
class Modes:
    """The lowest modes: frequencies (Hz), and shapes as w at the mesh nodes (normalised, tip > 0)."""

    frequencies: np.ndarray
    nodes: np.ndarray  # (K,) arc length of the mesh nodes, m
    shapes: np.ndarray  # (count, K)


def _mesh(beam: Beam, elements: int) -> np.ndarray:
    """Nodes on [0, L] with a node at every extra mass's boundary, about ``elements`` in all."""
    L = beam.length
    breaks = {0.0, L}
    for p in beam.point_masses:
        breaks.add(p.position)
    for q in beam.line_masses:
        breaks.update((q.start, q.end))
    edges = np.array(sorted(b for b in breaks if 0.0 <= b <= L))
    edges = edges[np.concatenate([[True], np.diff(edges) > 1e-12 * L])]
    nodes = [0.0]
    for a, b in itertools.pairwise(edges):
        n = max(1, round(elements * (b - a) / L))
        nodes.extend(np.linspace(a, b, n + 1)[1:])
    return np.array(nodes)


def _element_matrices(h: float, ei: float, m: float, n_a: float, n_b: float):
    """Stiffness, consistent mass and geometric stiffness of one Hermite element of length h, with
    tension varying linearly from n_a to n_b."""
    k = ei / h**3 * np.array(
        [[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
         [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]]
    )  # fmt: skip
    mm = m * h / 420.0 * np.array(
        [[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
         [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]]
    )  # fmt: skip
    kg = np.zeros((4, 4))
    for xi, wgt in zip((-math.sqrt(0.6), 0.0, math.sqrt(0.6)), (5 / 9, 8 / 9, 5 / 9), strict=True):
        x = 0.5 * (xi + 1.0)  # in [0, 1]
        # derivatives of the Hermite shape functions with respect to s
        d = np.array([(-6 * x + 6 * x * x) / h, 1 - 4 * x + 3 * x * x, (6 * x - 6 * x * x) / h, -2 * x + 3 * x * x])
        tension = n_a + (n_b - n_a) * x
        kg += 0.5 * wgt * h * tension * np.outer(d, d)
    return k, mm, kg


def modal_analysis(beam: Beam, count: int = 2, elements: int = 60) -> Modes:
    """The ``count`` lowest bending modes of ``beam``, clamped at s = 0, free at s = L."""
    x = _mesh(beam, elements)
    mid = 0.5 * (x[:-1] + x[1:])
    h = np.diff(x)
    ei = np.full(len(h), beam.bending_stiffness)
    m = np.full(len(h), beam.mass_per_length)
    q = np.full(len(h), beam.weight_per_length)
    for lm in beam.line_masses:
        inside = (mid > lm.start) & (mid < lm.end)
        ell = lm.end - lm.start
        m[inside] += lm.mass / ell
        q[inside] += lm.weight / ell
        ei[inside] *= lm.stiffness_factor
    # Tension at each element's two ends: the weight distal of there (the line loads of the elements
    # beyond, the point weights at or beyond the element's distal node).
    tension_distal = np.append(np.cumsum((q * h)[::-1])[::-1][1:], 0.0)
    for p in beam.point_masses:
        tension_distal[x[1:] <= p.position + 1e-12 * beam.length] += p.weight
    tension_proximal = tension_distal + q * h
    dofs = 2 * len(x)
    K = np.zeros((dofs, dofs))
    M = np.zeros((dofs, dofs))
    for e in range(len(h)):
        k, mm, kg = _element_matrices(h[e], ei[e], m[e], tension_proximal[e], tension_distal[e])
        sl = slice(2 * e, 2 * e + 4)
        K[sl, sl] += k + kg
        M[sl, sl] += mm
    for p in beam.point_masses:
        i = int(np.argmin(np.abs(x - p.position)))
        M[2 * i, 2 * i] += p.mass
    free = slice(2, dofs)  # the clamp: w(0) = w_s(0) = 0
    omega2, vectors = eigh(K[free, free], M[free, free], subset_by_index=[0, count - 1])
    shapes = np.zeros((count, len(x)))
    shapes[:, 1:] = vectors[0::2, :].T
    shapes /= shapes[:, -1:]
    return Modes(frequencies=np.sqrt(np.maximum(omega2, 0.0)) / (2 * math.pi), nodes=x, shapes=shapes)


def beam_from_catheter(
    catheter: Catheter,
    *,
    water: bool = True,
    gravity: bool = True,
    added_mass_coefficient: float = 1.0,
    sets: str = "spread",
) -> Beam:
    """The beam of a catheter description.

    ``water``: the catheter in its environment's fluid (lumen water, added mass ``Ca`` times the
    displaced water, buoyancy of the tube); ``False``: in vacuum. ``gravity``: the environment's
    gravity (must lie along the catheter, +z); ``False``: none. ``sets``: where the coil sets'
    masses go (see the module docstring).
    """
    if sets not in SET_MASS_PLACEMENTS:
        raise ValueError(f"sets must be one of {SET_MASS_PLACEMENTS}, got {sets!r}")
    tube = catheter.tube
    rho_f = catheter.fluid_density if water else 0.0
    g = np.asarray(catheter.gravity, float) if gravity else np.zeros(3)
    if np.hypot(g[0], g[1]) > 1e-12 * max(1.0, float(np.linalg.norm(g))):
        raise ValueError(f"gravity {g.tolist()} is not along the catheter (+z): the rest shape is not straight")
    gz = float(g[2])
    outer = math.pi / 4 * tube.outer_diameter**2
    lumen = math.pi / 4 * tube.inner_diameter**2
    m = tube.density * tube.wall_area + rho_f * lumen + added_mass_coefficient * rho_f * outer
    weight = (tube.density - rho_f) * tube.wall_area * gz
    points: list[PointMass] = []
    lines: list[LineMass] = []
    for s in catheter.coil_sets:
        if sets == "spread" and s.length > 0.0:
            lines.append(LineMass(s.start, s.position, s.mass, s.mass * gz, s.stiffness_factor))
            continue
        if s.length > 0.0 and s.stiffness_factor != 1.0:
            lines.append(LineMass(s.start, s.position, 0.0, 0.0, s.stiffness_factor))
        where = s.position - 0.5 * s.length if sets == "lumped" else s.position
        points.append(PointMass(where, s.mass, s.mass * gz))
    return Beam(tube.length, tube.bending_stiffness, m, weight, tuple(points), tuple(lines))


def catheter_frequencies(path: str | Path, count: int = 2, elements: int = 60, **beam_options) -> np.ndarray:
    """The ``count`` lowest bending frequencies (Hz) of the catheter YAML at ``path``."""
    return modal_analysis(beam_from_catheter(load_catheter(path), **beam_options), count, elements).frequencies


def cantilever_beta_l(n: int) -> float:
    """The n-th (1-based) root of 1 + cos(x) cosh(x) = 0: omega = (beta L)^2 sqrt(EI / (m L^4))."""
    return tip_mass_beta_l(n, 0.0)


def tip_mass_beta_l(n: int, mass_ratio: float) -> float:
    """The n-th root of the cantilever with a tip point mass M, ``mass_ratio`` = M / (m L)::

        1 + cos x cosh x + mass_ratio x (cos x sinh x - sin x cosh x) = 0.

    Divided by cosh x to stay finite; the n-th root lies in ((n - 1) pi, n pi) for any ratio >= 0
    (it falls from the plain cantilever's towards (n - 1) pi as the mass grows; the first towards 0).
    """

    def f(x: float) -> float:
        return 1.0 / math.cosh(x) + math.cos(x) + mass_ratio * x * (math.cos(x) * math.tanh(x) - math.sin(x))

    lo, hi = (n - 1) * math.pi + 1e-9, n * math.pi
    return float(brentq(f, lo, hi, xtol=1e-14, rtol=1e-15))
