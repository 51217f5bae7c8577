"""Static Kirchhoff rod reference solver: clamped, inextensible, unshearable, dead loads and magnetic couples.

This module is an independent continuum reference for the discrete catheter model of magcath_ros. It is
deliberately written without importing or reading ``magcath_ros``; it parses the catheter YAML itself.

Model (SI units throughout)
---------------------------
Arc length ``s`` in [0, L] (m). Clamp at s = 0: p(0) = 0, R(0) = I. The undeformed rod lies along the
base +z axis; the tangent is R e3 (body z). State along the rod:

* ``p(s)`` position (m, world/base frame), ``R(s)`` rotation world-from-body,
* ``n(s)`` internal force (N, world), ``m(s)`` internal moment (N m, world): the force and moment the distal
  part (s+) exerts on the proximal part across the cut at s.

Equations::

    p' = R e3
    R' = R hat(u),       u = K(s)^-1 R^T m + u0          (body curvature, 1/m; u0 rest curvature, body frame)
    n' = -f(s)                                            (f distributed force, N/m, world)
    m' = -(R e3) x n - l(s)                               (l distributed couple, N m/m, world)

with K(s) = c(s) diag(EI, EI, GJ) (N m^2), c(s) a per-section stiffness factor (1 outside sections).
Point loads at s_i (force F_i in N, couple T_i in N m, world) make n and m jump::

    n(s_i-) = n(s_i+) + F_i,    m(s_i-) = m(s_i+) + T_i,

and at the free tip n(L) = tip_force + (point forces at L), m(L) = tip_moment + (point couples at L).

A coil set with body-frame magnetic moment mu_body = sum_coils turns * current * area * axis (A m^2) in
a uniform field B (T, world) carries the couple T = (R(s_i) mu_body) x B. Its weight mass * g (no buoyancy)
is a point force at s_i. The tube's weight per length is f = (rho - rho_fluid) * A_wall * g.

Higher-fidelity "section" model: a coil set may instead occupy a stiffer section [s_i - ell, s_i] whose
stiffness is multiplied by a factor, with its couple and weight spread uniformly over the section::

    l(s) = (R(s) mu_body / ell) x B,    f(s) += mass * g / ell        for s in [s_i - ell, s_i].

Solution method
---------------
All forces are dead loads, so n(s) is known in closed form (sum of the loads distal of s). Only the
proximal moment m(0) is unknown. The rod is split into ``segments`` shooting intervals (1 = simple
shooting); unknowns are m(0) and, at every interior node, the rotation (body-frame rotation vector
correction) and moment. Each interval is integrated with scipy's DOP853, piecewise between load points and
section boundaries, together with the exact variational (sensitivity) equations, and a damped Newton
iteration drives the tip moment condition and the node continuity mismatches to zero.

Load continuation: all loads (currents, distributed and point forces, tip loads, rest curvature) are scaled
by lambda, ramped from 0 (straight rod, exact solution m = 0) to 1 in adaptive steps with a tangent/secant
predictor and a bound on the Newton correction, so the solver follows the equilibrium branch that a real
catheter reaches when its loads are ramped up from zero. A step is rejected (and refined) when the number of
eigenvalues of the shooting Jacobian with negative real part changes, which catches jumps onto an unstable
branch (e.g. the near-straight state of a nearly anti-aligned coil). Only a bifurcation met exactly (a
perfectly anti-aligned coil) is crossed, at the smallest step, and flagged with ``stable_path=False``.
Limit points (snap-through) along the path are not passed; the solver then reports ``converged=False``.

Internally the problem is non-dimensionalised with the length L, the bending stiffness EI (moments in
units of EI/L, forces in EI/L^2), so tolerances are relative to the rod's own scales.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path

import numpy as np
import yaml
from scipy.integrate import solve_ivp

__all__ = [
    "CoilSet",
    "ReferenceSolution",
    "RodSpec",
    "Section",
    "rod_from_yaml",
    "rod_with_sections_from_yaml",
    "solve_reference",
]

_E3 = np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------------------------------------------
# Small rotation helpers
# ----------------------------------------------------------------------------------------------------------------
def _hat(v: np.ndarray) -> np.ndarray:
    """Skew matrix: hat(v) w = v x w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _expm_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp(hat(w))."""
    th = float(np.linalg.norm(w))
    W = _hat(w)
    if th < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + math.sin(th) / th * W + (1.0 - math.cos(th)) / th**2 * W @ W


def _logm_so3(R: np.ndarray) -> np.ndarray:
    """vee(log(R)) for a rotation matrix R (rotation vector, rad)."""
    c = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    th = math.acos(c)
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return v * (1.0 + th**2 / 6.0)
    if th > math.pi - 1e-6:
        # near pi: axis from the symmetric part
        B = 0.5 * (R + np.eye(3))
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
        axis /= np.linalg.norm(axis)
        if np.dot(axis, v) < 0:
            axis = -axis
        return th * axis
    return th / math.sin(th) * v


def _dlog_right_inv(e: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian of SO(3): log(exp(hat(e)) exp(hat(d))) = e + J_r^-1(e) d + O(d^2)."""
    th = float(np.linalg.norm(e))
    E = _hat(e)
    if th < 1e-6:
        return np.eye(3) + 0.5 * E + E @ E / 12.0
    c = 1.0 / th**2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    return np.eye(3) + 0.5 * E + c * E @ E


def _orthonormalize(Rs: np.ndarray) -> np.ndarray:
    """Project (k,3,3) nearly orthogonal matrices onto SO(3) (polar decomposition)."""
    U, _, Vt = np.linalg.svd(Rs)
    return U @ Vt


# ----------------------------------------------------------------------------------------------------------------
# Problem description
# ----------------------------------------------------------------------------------------------------------------
def _vec3(v, name: str) -> np.ndarray:
    a = np.array(v, dtype=float).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got {v!r}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {v!r}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CoilSet:
    """A set of coils rigidly attached to the rod at arc length ``position``.

    Attributes:
        name: set name.
        position: arc length from the clamp (m), 0 <= position <= L; loads at 0 are taken by the clamp.
        weight: weight force of the set (N, world), mass * g.
        mu_per_ampere: (3, n_coils) body-frame magnetic moment per ampere of each coil (A m^2 / A),
            turns * area * axis.
        currents: (n_coils,) coil currents (A).
        coil_names: names of the coils, in column order.
    """

    name: str
    position: float
    weight: np.ndarray
    mu_per_ampere: np.ndarray
    currents: np.ndarray
    coil_names: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "weight", _vec3(self.weight, f"{self.name}.weight"))
        mpa = np.array(self.mu_per_ampere, dtype=float).reshape(3, -1)
        cur = np.array(self.currents, dtype=float).reshape(-1)
        if mpa.shape[1] != cur.shape[0]:
            raise ValueError(f"coil set {self.name}: {mpa.shape[1]} coils but {cur.shape[0]} currents")
        mpa.setflags(write=False)
        cur.setflags(write=False)
        object.__setattr__(self, "mu_per_ampere", mpa)
        object.__setattr__(self, "currents", cur)

    @property
    def mu_body(self) -> np.ndarray:
        """Total body-frame magnetic moment (A m^2)."""
        return self.mu_per_ampere @ self.currents


@dataclass(frozen=True)
class Section:
    """Model coil set ``set_name`` as a stiffer section of real length ``length`` (m) ending at its position.

    Inside [position - length, position] the stiffness is multiplied by ``stiffness_factor`` and the set's
    couple and weight are distributed uniformly over the section.
    """

    set_name: str
    length: float
    stiffness_factor: float = 1.0


@dataclass(frozen=True, eq=False)
class RodSpec:
    """Everything the reference solver needs (SI units, world = base frame at the clamp).

    Attributes:
        length: rod length L (m).
        EI: bending stiffness (N m^2) about body x and y.
        GJ: torsional stiffness (N m^2) about body z.
        distributed_force: tube load per length f (N/m, world), e.g. buoyancy-corrected weight.
        coil_sets: point (or section) coil sets.
        field: uniform magnetic field B (T, world).
        tip_force: dead force at the tip (N, world).
        tip_moment: dead couple at the tip (N m, world).
        rest_curvature: constant body-frame rest curvature u0 (1/m).
        sections: coil sets modelled as stiffer sections with distributed loads (see ``Section``).
    """

    length: float
    EI: float
    GJ: float
    distributed_force: np.ndarray = dc_field(default_factory=lambda: np.zeros(3))
    coil_sets: tuple[CoilSet, ...] = ()
    field: np.ndarray = dc_field(default_factory=lambda: np.zeros(3))
    tip_force: np.ndarray = dc_field(default_factory=lambda: np.zeros(3))
    tip_moment: np.ndarray = dc_field(default_factory=lambda: np.zeros(3))
    rest_curvature: np.ndarray = dc_field(default_factory=lambda: np.zeros(3))
    sections: tuple[Section, ...] = ()

    def __post_init__(self):
        for name in ("distributed_force", "field", "tip_force", "tip_moment", "rest_curvature"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))
        object.__setattr__(self, "coil_sets", tuple(self.coil_sets))
        object.__setattr__(self, "sections", tuple(self.sections))
        if not (self.length > 0 and self.EI > 0 and self.GJ > 0):
            raise ValueError("length, EI and GJ must be positive")
        names = [c.name for c in self.coil_sets]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate coil set names: {names}")
        for c in self.coil_sets:
            if not (-1e-12 <= c.position <= self.length * (1 + 1e-12)):
                raise ValueError(f"coil set {c.name}: position {c.position} outside [0, {self.length}]")
        seen = set()
        intervals = []
        for sec in self.sections:
            if sec.set_name not in names:
                raise ValueError(f"section refers to unknown coil set {sec.set_name!r}")
            if sec.set_name in seen:
                raise ValueError(f"two sections for coil set {sec.set_name!r}")
            seen.add(sec.set_name)
            pos = self.coil_sets[names.index(sec.set_name)].position
            if not (sec.length > 0 and sec.stiffness_factor > 0):
                raise ValueError(f"section {sec.set_name}: length and stiffness_factor must be positive")
            if pos - sec.length < -1e-12:
                raise ValueError(f"section {sec.set_name} starts before the clamp")
            intervals.append((pos - sec.length, pos))
        intervals.sort()
        for (_, b0), (a1, _) in itertools.pairwise(intervals):
            if a1 < b0 - 1e-12:
                raise ValueError("sections overlap")

    def coil_set(self, name: str) -> CoilSet:
        for c in self.coil_sets:
            if c.name == name:
                return c
        raise KeyError(name)


# ----------------------------------------------------------------------------------------------------------------
# YAML
# ----------------------------------------------------------------------------------------------------------------
def _tube_properties(cat: Mapping, youngs_modulus: float | None, poisson_ratio: float | None):
    Do = float(cat["outer_diameter"])
    Di = float(cat["inner_diameter"])
    E = float(cat["youngs_modulus"] if youngs_modulus is None else youngs_modulus)
    nu = float(cat["poisson_ratio"] if poisson_ratio is None else poisson_ratio)
    I = math.pi / 64.0 * (Do**4 - Di**4)  # noqa: E741
    J = 2.0 * I
    G = E / (2.0 * (1.0 + nu))
    area = math.pi / 4.0 * (Do**2 - Di**2)
    return E * I, G * J, area


def rod_from_yaml(
    path: str | Path,
    currents: Mapping[str, float] | None = None,
    field=(0.0, 0.0, 0.0),
    tip_force=None,
    tip_moment=None,
    youngs_modulus: float | None = None,
    *,
    poisson_ratio: float | None = None,
    gravity=None,
    rest_curvature=(0.0, 0.0, 0.0),
    sections: Sequence[Section] = (),
) -> RodSpec:
    """Build a ``RodSpec`` from a catheter description YAML (see msg_config/prototype.yaml).

    Args:
        path: YAML file with ``catheter``, ``environment``, ``coil_sets`` and optional ``external_loads``.
        currents: coil name -> current (A). Coils not named carry 0 A; unknown names raise ValueError.
        field: uniform field B (T, world).
        tip_force, tip_moment: dead tip loads (N, N m, world); None takes ``external_loads`` from the YAML
            (zero if absent).
        youngs_modulus, poisson_ratio: overrides of the YAML values (Pa, -).
        gravity: override of environment.gravity (m/s^2, world); (0, 0, 0) makes the rod weightless.
        rest_curvature: body-frame rest curvature u0 (1/m).
        sections: coil sets to model as stiffer sections (see ``Section``).
    """
    with open(path) as fh:
        doc = yaml.safe_load(fh)
    cat = doc["catheter"]
    env = doc.get("environment", {}) or {}
    L = float(cat["length"])
    EI, GJ, area = _tube_properties(cat, youngs_modulus, poisson_ratio)
    g = np.array(env.get("gravity", [0.0, 0.0, 0.0]) if gravity is None else gravity, dtype=float)
    rho_f = float(env.get("fluid_density", 0.0))
    f = (float(cat["density"]) - rho_f) * area * g

    currents = dict(currents or {})
    known = set()
    sets = []
    for cs in doc.get("coil_sets", []) or []:
        coils = cs.get("coils", []) or []
        names = tuple(str(c["name"]) for c in coils)
        cols = []
        for c in coils:
            axis = np.array(c["axis"], dtype=float)
            axis = axis / np.linalg.norm(axis)
            cols.append(float(c["turns"]) * float(c["area"]) * axis)
        mpa = np.array(cols, dtype=float).T.reshape(3, len(coils))
        cur = np.array([float(currents.get(n, 0.0)) for n in names])
        known.update(names)
        sets.append(
            CoilSet(
                name=str(cs["name"]),
                position=float(cs["position"]),
                weight=float(cs.get("mass", 0.0)) * g,
                mu_per_ampere=mpa,
                currents=cur,
                coil_names=names,
            )
        )
    unknown = sorted(set(currents) - known)
    if unknown:
        raise ValueError(f"unknown coil names {unknown}; known: {sorted(known)}")

    ext = doc.get("external_loads", {}) or {}
    tf = ext.get("tip_force", [0.0, 0.0, 0.0]) if tip_force is None else tip_force
    tm = ext.get("tip_moment", [0.0, 0.0, 0.0]) if tip_moment is None else tip_moment
    return RodSpec(
        length=L,
        EI=EI,
        GJ=GJ,
        distributed_force=f,
        coil_sets=tuple(sets),
        field=field,
        tip_force=tf,
        tip_moment=tm,
        rest_curvature=rest_curvature,
        sections=tuple(sections),
    )


def rod_with_sections_from_yaml(
    path: str | Path,
    currents: Mapping[str, float] | None,
    field,
    section_lengths: Mapping[str, float] | float,
    stiffness_factor: Mapping[str, float] | float = 1.0,
    **kwargs,
) -> RodSpec:
    """Higher-fidelity spec: every coil set (or those named in ``section_lengths``) becomes a stiffer section.

    Args:
        section_lengths: set name -> real section length (m), or one length for every set.
        stiffness_factor: set name -> stiffness multiplier, or one factor for every section.
        **kwargs: passed to ``rod_from_yaml`` (tip loads, youngs_modulus, gravity, rest_curvature, ...).
    """
    base = rod_from_yaml(path, currents, field, **kwargs)
    names = [c.name for c in base.coil_sets]
    lengths = {n: float(section_lengths) for n in names} if np.isscalar(section_lengths) else dict(section_lengths)
    for n in lengths:
        if n not in names:
            raise ValueError(f"unknown coil set {n!r}; known: {names}")
    secs = []
    for n, ell in lengths.items():
        fac = float(stiffness_factor) if np.isscalar(stiffness_factor) else float(stiffness_factor.get(n, 1.0))
        secs.append(Section(set_name=n, length=float(ell), stiffness_factor=fac))
    return RodSpec(
        length=base.length,
        EI=base.EI,
        GJ=base.GJ,
        distributed_force=base.distributed_force,
        coil_sets=base.coil_sets,
        field=base.field,
        tip_force=base.tip_force,
        tip_moment=base.tip_moment,
        rest_curvature=base.rest_curvature,
        sections=tuple(secs),
    )


# ----------------------------------------------------------------------------------------------------------------
# Discretisation into pieces with constant coefficients (non-dimensional)
# ----------------------------------------------------------------------------------------------------------------
@dataclass
class _Piece:
    a: float  # non-dimensional start s/L
    b: float  # non-dimensional end
    kinv: np.ndarray  # EI / K_i (dimensionless), body frame
    f_nd: np.ndarray  # distributed force, units EI/L^3 (per unit s/L: EI/L^2), at lambda = 1
    n_end: np.ndarray  # n(b-) in EI/L^2 at lambda = 1
    mu_d: np.ndarray | None  # distributed magnetic moment, (R mu_d) x B is the couple per unit s/L in EI/L
    mu_end: np.ndarray | None  # point moment at b (couple (R mu_end) x B in EI/L), applied when crossing b
    segment: int = 0


class _Problem:
    def __init__(self, spec: RodSpec, segments: int):
        self.spec = spec
        L, EI = spec.length, spec.EI
        self.L, self.EI = L, EI
        self.Fs = EI / L**2  # force scale
        self.Ms = EI / L  # moment scale
        self.B = np.array(spec.field, dtype=float)
        self.u0 = np.array(spec.rest_curvature) * L
        self.tip_moment = np.array(spec.tip_moment) / self.Ms
        kinv0 = np.array([1.0, 1.0, EI / spec.GJ])

        secmap = {s.set_name: s for s in spec.sections}
        points = []  # (pos_nd, F_nd, mu_nd)
        secs = []  # (a, b, factor, f_nd, mu_d_nd)
        for c in spec.coil_sets:
            pos = c.position / L
            if c.name in secmap:
                sec = secmap[c.name]
                ell = sec.length / L
                secs.append(
                    (
                        max(pos - ell, 0.0),
                        pos,
                        sec.stiffness_factor,
                        c.weight / self.Fs / ell,
                        c.mu_body / self.Ms / ell,
                    )
                )
            elif pos > 1e-14:
                points.append((pos, c.weight / self.Fs, c.mu_body / self.Ms))
        nodes = np.linspace(0.0, 1.0, max(int(segments), 1) + 1)
        brk = sorted({0.0, 1.0, *nodes.tolist(), *[p[0] for p in points], *[s[0] for s in secs], *[s[1] for s in secs]})
        merged = [brk[0]]
        for x in brk[1:]:
            if x - merged[-1] > 1e-12:
                merged.append(x)
        merged[-1] = 1.0
        self.nodes = np.array([merged[int(np.argmin(np.abs(np.array(merged) - x)))] for x in nodes])
        f_tube = np.array(spec.distributed_force) * L / self.Fs  # per unit s/L

        pieces = []
        for a, b in itertools.pairwise(merged):
            mid = 0.5 * (a + b)
            kinv = kinv0.copy()
            f_nd = f_tube.copy()
            mu_d = None
            for sa, sb, fac, fw, mud in secs:
                if sa <= mid <= sb:
                    kinv = kinv0 / fac
                    f_nd = f_nd + fw
                    mu_d = mud if mu_d is None else mu_d + mud
            mu_end = None
            for pos, _, mu in points:
                if abs(pos - b) <= 1e-12:
                    mu_end = mu if mu_end is None else mu_end + mu
            seg = int(np.searchsorted(self.nodes, mid) - 1)
            pieces.append(_Piece(a, b, kinv, f_nd, np.zeros(3), mu_d, mu_end, seg))
        # n(b-) by a sweep from the tip: n(b-) = F_tip + sum_{s_i >= b} F_i + int_b^1 f
        n = np.array(spec.tip_force) / self.Fs
        for pc in reversed(pieces):
            for pos, F, _ in points:
                if abs(pos - pc.b) <= 1e-12:
                    n = n + F
            pc.n_end = n.copy()
            n = n + pc.f_nd * (pc.b - pc.a)
        self.pieces = pieces
        self.nseg = len(self.nodes) - 1
        self.seg_pieces = [[pc for pc in pieces if pc.segment == j] for j in range(self.nseg)]
        self.nx = 3 + 6 * (self.nseg - 1)

    # ------------------------------------------------------------------------------------------------------------
    def _rhs(self, pc: _Piece, lam: float, var: bool, k: int):
        kinv = pc.kinv
        u0 = lam * self.u0
        c1 = -lam * pc.f_nd
        c0 = lam * (pc.n_end + pc.f_nd * pc.b)  # n(s) = c0 + c1 s
        B = self.B
        mu_d = None if pc.mu_d is None else lam * pc.mu_d
        hatE3 = _hat(_E3)
        hatB = _hat(B)
        hat_mu_d = None if mu_d is None else _hat(mu_d)

        def rhs(s, y):
            R = y[3:12].reshape(3, 3)
            m = y[12:15]
            mb = R.T @ m
            u = kinv * mb + u0
            t = R[:, 2]
            n = c0 + c1 * s
            dy = np.empty_like(y)
            dy[0:3] = t
            dy[3:12] = (R @ _hat(u)).ravel()
            dm = _cross(n, t)
            if mu_d is not None:
                dm -= _cross(R @ mu_d, B)
            dy[12:15] = dm
            if var:
                Phi = y[15:].reshape(6, k)
                A = np.zeros((6, 6))
                A[0:3, 0:3] = kinv[:, None] * _hat(mb) - _hat(u)
                A[0:3, 3:6] = kinv[:, None] * R.T
                A31 = -_hat(n) @ R @ hatE3
                if hat_mu_d is not None:
                    A31 -= hatB @ R @ hat_mu_d
                A[3:6, 0:3] = A31
                dy[15:] = (A @ Phi).ravel()
            return dy

        return rhs

    def integrate_segment(self, j, lam, R0, m0, p0, *, var, dense, rtol, atol):
        """Integrate segment j from (R0, m0, p0). Returns (p, R, m, Phi, dense_list, ok)."""
        k = 3 if j == 0 else 6
        y = np.concatenate([p0, R0.ravel(), m0])
        if var:
            Phi = np.zeros((6, k))
            if j == 0:
                Phi[3:6, 0:3] = np.eye(3)
            else:
                Phi[:, :] = np.eye(6)
            y = np.concatenate([y, Phi.ravel()])
        out = []
        hatB = _hat(self.B)
        for pc in self.seg_pieces[j]:
            sol = solve_ivp(
                self._rhs(pc, lam, var, k), (pc.a, pc.b), y, method="DOP853", rtol=rtol, atol=atol, dense_output=dense
            )
            if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
                return None
            y = sol.y[:, -1].copy()
            if dense:
                out.append((pc, sol.sol))
            if pc.mu_end is not None:
                R = y[3:12].reshape(3, 3)
                mu = lam * pc.mu_end
                y[12:15] -= _cross(R @ mu, self.B)
                if var:
                    Phi = y[15:].reshape(6, k)
                    Phi[3:6, :] -= hatB @ R @ _hat(mu) @ Phi[0:3, :]
                    y[15:] = Phi.ravel()
        p = y[0:3]
        R = y[3:12].reshape(3, 3)
        m = y[12:15]
        Phi = y[15:].reshape(6, k) if var else None
        return p, R, m, Phi, out

    # ------------------------------------------------------------------------------------------------------------
    def evaluate(self, lam, state, *, var, dense=False, rtol, atol):
        """Residual (and Jacobian w.r.t. the corrections) of a shooting state.

        state = (m0, [R_j], [m_j]) with node values for j = 1..nseg-1 (non-dimensional moments).
        """
        m0, Rn, mn = state
        N = self.nseg
        r = np.zeros(self.nx)
        J = np.zeros((self.nx, self.nx)) if var else None
        pieces = []
        p = np.zeros(3)
        for j in range(N):
            R0 = np.eye(3) if j == 0 else Rn[j - 1]
            mm = m0 if j == 0 else mn[j - 1]
            res = self.integrate_segment(j, lam, R0, mm, p, var=var, dense=dense, rtol=rtol, atol=atol)
            if res is None:
                return None
            p, R, m, Phi, out = res
            pieces.extend(out)
            col = slice(0, 3) if j == 0 else slice(3 + 6 * (j - 1), 3 + 6 * j)
            if j < N - 1:
                E = Rn[j].T @ R
                row = 6 * j
                e = _logm_so3(E)
                r[row : row + 3] = e
                r[row + 3 : row + 6] = m - mn[j]
                if var:
                    Jinv = _dlog_right_inv(e)
                    J[row : row + 3, col] = Jinv @ Phi[0:3, :]
                    J[row + 3 : row + 6, col] = Phi[3:6, :]
                    nc = 3 + 6 * j
                    J[row : row + 3, nc : nc + 3] = -Jinv @ E.T
                    J[row + 3 : row + 6, nc + 3 : nc + 6] = -np.eye(3)
            else:
                row = 6 * j
                r[row : row + 3] = m - lam * self.tip_moment
                if var:
                    J[row : row + 3, col] = Phi[3:6, :]
        return r, J, pieces, p, R

    @staticmethod
    def update(state, dx):
        m0, Rn, mn = state
        m0 = m0 + dx[0:3]
        Rn2, mn2 = [], []
        for j in range(len(Rn)):
            c = 3 + 6 * j
            Rn2.append(Rn[j] @ _expm_so3(dx[c : c + 3]))
            mn2.append(mn[j] + dx[c + 3 : c + 6])
        return m0, Rn2, mn2

    @staticmethod
    def difference(a, b):
        """Tangent-space difference a - b (same layout as dx)."""
        d = [a[0] - b[0]]
        for Ra, Rb, ma, mb in zip(a[1], b[1], a[2], b[2], strict=True):
            d.append(_logm_so3(Rb.T @ Ra))
            d.append(ma - mb)
        return np.concatenate(d)

    def zero_state(self):
        return np.zeros(3), [np.eye(3)] * (self.nseg - 1), [np.zeros(3)] * (self.nseg - 1)

    def newton(self, lam, state, *, rtol, atol, tol, max_iter, max_correction):
        """Damped Newton. Returns (state, residual_norm, iterations, ok, J)."""
        start = state
        ev = self.evaluate(lam, state, var=True, rtol=rtol, atol=atol)
        if ev is None:
            return state, np.inf, 0, False, None
        r, J, *_ = ev
        rn = float(np.max(np.abs(r)))
        floor = 1e3 * tol
        for it in range(1, max_iter + 1):
            if rn < tol:
                return state, rn, it - 1, True, J
            try:
                dx = np.linalg.solve(J, -r)
            except np.linalg.LinAlgError:
                dx = np.linalg.lstsq(J, -r, rcond=None)[0]
            step = 1.0
            accepted = False
            while step > 1e-3:
                trial = self.update(state, step * dx)
                if np.max(np.abs(self.difference(trial, start))) > max_correction:
                    step *= 0.5
                    continue
                ev = self.evaluate(lam, trial, var=True, rtol=rtol, atol=atol)
                if ev is not None:
                    r2, J2, *_ = ev
                    rn2 = float(np.max(np.abs(r2)))
                    if rn2 < (1.0 - 1e-4 * step) * rn or rn2 < tol:
                        state, r, J, rn = trial, r2, J2, rn2
                        accepted = True
                        break
                step *= 0.5
            if not accepted:
                # at the integration noise floor a full step may not reduce the residual any further
                return state, rn, it, rn < floor, J
        return state, rn, max_iter, rn < tol, J


# ----------------------------------------------------------------------------------------------------------------
# Solution
# ----------------------------------------------------------------------------------------------------------------
@dataclass
class ReferenceSolution:
    """Equilibrium of a ``RodSpec`` (SI units, world frame).

    Attributes:
        spec: the solved problem.
        m0: internal moment at the clamp m(0+) (N m, world): the moment the rod exerts on the clamp.
        converged: Newton (and continuation) converged to the requested tolerance.
        residual: max-norm of the shooting residual, dimensionless (tip-moment mismatch in units EI/L,
            node rotation mismatch in rad, node moment mismatch in EI/L).
        tip_position: p(L) (m). tip_rotation: R(L).
        solve_time: wall time of ``solve_reference`` (s).
        continuation_steps, newton_iterations: work counters. message: human-readable status.
        stable_path: False if the continuation had to let an eigenvalue of the shooting Jacobian cross into
            Re < 0 (a bifurcation met exactly, e.g. a perfectly anti-aligned coil): the result may be unstable.
    """

    spec: RodSpec
    m0: np.ndarray
    converged: bool
    residual: float
    tip_position: np.ndarray
    tip_rotation: np.ndarray
    solve_time: float
    continuation_steps: int
    newton_iterations: int
    message: str
    stable_path: bool = True
    _pieces: list = dc_field(default_factory=list, repr=False)
    _problem: _Problem | None = dc_field(default=None, repr=False)
    _state: tuple | None = dc_field(default=None, repr=False)

    def _eval(self, s) -> tuple[np.ndarray, list]:
        s = np.atleast_1d(np.asarray(s, dtype=float))
        L = self.spec.length
        if np.any(s < -1e-12 * L) or np.any(s > L * (1 + 1e-12)):
            raise ValueError("s outside [0, L]")
        x = np.clip(s / L, 0.0, 1.0)
        starts = np.array([pc.a for pc, _ in self._pieces])
        idx = np.clip(np.searchsorted(starts, x, side="right") - 1, 0, len(starts) - 1)
        Y = np.empty((len(x), 15))
        for i in np.unique(idx):
            sel = idx == i
            Y[sel] = self._pieces[i][1](x[sel])[:15].T
        return Y, [self._pieces[i][0] for i in idx]

    def positions(self, s) -> np.ndarray:
        """p(s) (m), shape (k, 3), from the DOP853 dense output (accurate to the solver tolerance)."""
        Y, _ = self._eval(s)
        return Y[:, 0:3] * self.spec.length

    def rotations(self, s) -> np.ndarray:
        """R(s) world-from-body, shape (k, 3, 3), dense output projected onto SO(3)."""
        Y, _ = self._eval(s)
        return _orthonormalize(Y[:, 3:12].reshape(-1, 3, 3))

    def moments(self, s) -> np.ndarray:
        """Internal moment m(s) (N m, world), shape (k, 3); at a point load this is m(s+)."""
        Y, _ = self._eval(s)
        return Y[:, 12:15] * (self.spec.EI / self.spec.length)

    def forces(self, s) -> np.ndarray:
        """Internal force n(s) (N, world) from the closed form, shape (k, 3); at a point load n(s+)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        _, pcs = self._eval(s)
        x = np.clip(s / self.spec.length, 0.0, 1.0)
        n = np.array([pc.n_end + pc.f_nd * (pc.b - xi) for pc, xi in zip(pcs, x, strict=True)])
        return n * (self.spec.EI / self.spec.length**2)

    def curvatures(self, s) -> np.ndarray:
        """Body-frame curvature u(s) = K^-1 R^T m + u0 (1/m), shape (k, 3)."""
        Y, pcs = self._eval(s)
        R = Y[:, 3:12].reshape(-1, 3, 3)
        mb = np.einsum("kji,kj->ki", R, Y[:, 12:15])
        kinv = np.array([pc.kinv for pc in pcs])
        return (kinv * mb) / self.spec.length + np.asarray(self.spec.rest_curvature)


# ----------------------------------------------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------------------------------------------
def _stability_index(J: np.ndarray) -> int:
    """Number of eigenvalues of the shooting Jacobian with negative real part (0 on the unloaded rod)."""
    return int(np.sum(np.linalg.eigvals(J).real < 0.0))


def _initial_state(problem: _Problem, initial):
    if initial is None:
        return None
    if isinstance(initial, ReferenceSolution):
        ms = problem.Ms
        m0 = np.asarray(initial.m0, dtype=float) / ms
        s_nodes = problem.nodes[1:-1] * problem.L
        if len(s_nodes) == 0:
            return m0, [], []
        Rs = initial.rotations(s_nodes)
        mm = initial.moments(s_nodes) / ms
        return m0, list(Rs), list(mm)
    m0 = np.asarray(initial, dtype=float).reshape(3) / problem.Ms
    if problem.nseg == 1:
        return m0, [], []
    # propagate the guess through the segments with a simple shooting pass
    state = [m0, [], []]
    p = np.zeros(3)
    R, m = np.eye(3), m0
    for j in range(problem.nseg - 1):
        res = problem.integrate_segment(j, 1.0, R, m, p, var=False, dense=False, rtol=1e-8, atol=1e-8)
        if res is None:
            return None
        p, R, m, _, _ = res
        state[1].append(R.copy())
        state[2].append(m.copy())
    return tuple(state)


def solve_reference(
    spec: RodSpec,
    *,
    rtol: float = 1e-12,
    atol: float | None = None,
    tol: float | None = None,
    initial=None,
    segments: int = 1,
    continuation: bool = True,
    continuation_rtol: float | None = None,
    initial_step: float = 0.25,
    min_step: float = 1e-5,
    max_step: float = 1.0,
    max_steps: int = 400,
    max_correction: float = 0.5,
    max_iter: int = 25,
) -> ReferenceSolution:
    """Solve the static Kirchhoff rod ``spec`` (see the module docstring for the equations).

    Accuracy / time trade-off: ``rtol`` (and ``atol``) set the DOP853 tolerances of the final solve on the
    non-dimensional state (positions in L, rotations, moments in EI/L); ``tol`` is the Newton stop on the
    max-norm of the non-dimensional shooting residual. Position errors are roughly (rtol + tol) * L times a
    modest condition factor. Measured on the prototype (two axial coils at 0.2 A, B = (-3, 0, 0) T): the
    default rtol = 1e-12 is within ~1e-12 m of an rtol = 1e-13 solve; rtol = 1e-8 gives ~5e-9 m; rtol = 1e-4
    with tol = 1e-3 still gives ~4e-7 m, far inside 0.1 mm. A warm start (``initial``) skips the continuation
    and is the cheapest way to solve a sequence of nearby load cases.

    Args:
        spec: the problem.
        rtol: relative tolerance of solve_ivp (DOP853) in the final solve.
        atol: absolute tolerance on the non-dimensional state; default ``rtol``.
        tol: Newton tolerance on the residual; default ``10 * rtol``.
        initial: warm start, a previous ``ReferenceSolution`` or m(0) (N m, world, shape (3,)). The solver
            first tries Newton at full load from it and falls back to continuation from zero.
        segments: number of shooting intervals (1 = simple shooting; use 2-8 for very large deflections).
        continuation: ramp the loads from 0 to 1 (recommended; False = Newton at full load from the straight
            rod or from ``initial``).
        continuation_rtol: solve_ivp rtol of the intermediate continuation steps; default max(rtol, 1e-7).
        initial_step, min_step, max_step: first, smallest and largest continuation step in lambda.
        max_steps: cap on continuation step attempts (accepted and rejected).
        max_correction: largest allowed Newton correction from the predictor within a continuation step
            (non-dimensional); keeps the solver on the branch it is following.
        max_iter: Newton iterations per solve.

    Returns:
        ReferenceSolution (check ``converged``).
    """
    t0 = time.perf_counter()
    problem = _Problem(spec, segments)
    atol = rtol if atol is None else atol
    tol = 10.0 * rtol if tol is None else tol
    c_rtol = max(rtol, 1e-7) if continuation_rtol is None else continuation_rtol
    c_atol = max(atol, c_rtol)
    c_tol = max(tol, 10 * c_rtol)
    n_newton = 0
    n_steps = 0
    state = None
    ok = False
    msg = ""
    stable_path = True
    notes: list[str] = []

    guess = _initial_state(problem, initial)
    if guess is not None:
        state, _, it, ok, _ = problem.newton(
            1.0, guess, rtol=rtol, atol=atol, tol=tol, max_iter=max_iter, max_correction=np.inf
        )
        n_newton += it
        msg = "warm start" if ok else "warm start failed; continuation from zero"
    if not ok and not continuation:
        start = problem.zero_state()
        state, _, it, ok, _ = problem.newton(
            1.0, start, rtol=rtol, atol=atol, tol=tol, max_iter=max_iter, max_correction=np.inf
        )
        n_newton += it
        msg = "direct Newton"
    if not ok and continuation:
        lam = 0.0
        cur = problem.zero_state()
        hist = [(0.0, cur)]
        dlam = initial_step
        stab_index = None
        tangent = None  # d(state)/d(lambda) at the first point, for the first predictor
        failed = False
        refined = gave_up = False
        c_iter = 12
        c_rtol0, c_atol0, c_tol0 = c_rtol, c_atol, c_tol
        attempts = 0
        while lam < 1.0:
            attempts += 1
            if attempts > max_steps:
                failed = True
                break
            lam_try = min(1.0, lam + dlam)
            h = lam_try - lam
            if len(hist) >= 2:
                (l1, s1), (l2, s2) = hist[-2], hist[-1]
                pred = problem.update(s2, problem.difference(s2, s1) * (h / (l2 - l1)))
            else:
                if tangent is None:
                    # tangent predictor dx/dlam = -J^-1 dr/dlam (finite difference in lambda)
                    tangent = np.zeros(problem.nx)
                    ev0 = problem.evaluate(lam, cur, var=True, rtol=c_rtol, atol=c_atol)
                    ev1 = problem.evaluate(lam + 1e-6, cur, var=False, rtol=c_rtol, atol=c_atol)
                    if ev0 is not None and ev1 is not None:
                        stab_index = _stability_index(ev0[1])
                        with contextlib.suppress(np.linalg.LinAlgError):
                            tangent = -np.linalg.solve(ev0[1], (ev1[0] - ev0[0]) / 1e-6)
                pred = problem.update(cur, tangent * h)
            new, _, it, ok_step, J_new = problem.newton(
                lam_try, pred, rtol=c_rtol, atol=c_atol, tol=c_tol, max_iter=c_iter, max_correction=max_correction
            )
            n_newton += it
            jumped = False
            if ok_step and J_new is not None and stab_index is not None:
                sgn = _stability_index(J_new)
                if sgn != stab_index:
                    # An eigenvalue of the shooting Jacobian crossed into Re < 0: the step either jumped onto
                    # another (unstable) branch or the path itself loses stability (an eigenvalue pair crosses
                    # zero, e.g. both bending planes of an anti-aligned coil at once, which leaves det J > 0).
                    # Refine; accept only at the smallest step.
                    if h > min_step * (1 + 1e-9):
                        jumped = True
                    elif not refined and (c_rtol > rtol or c_tol > tol):
                        # an imperfection may be below the continuation tolerance: retry at the final ones
                        jumped = refined = True
                        c_rtol, c_atol, c_tol, c_iter = rtol, atol, tol, max_iter
                        notes.append(f"refined tolerances at lambda = {lam:.6g}")
                    else:
                        stab_index = sgn
                        stable_path = False
                        notes.append(f"stability index of the shooting Jacobian changed at lambda = {lam_try:.6g}")
            if ok_step and not jumped:
                lam = lam_try
                cur = new
                hist.append((lam, cur))
                n_steps += 1
                if it <= 3:
                    dlam = min(2.0 * dlam, max_step)
                elif it >= 7:
                    dlam *= 0.6
            elif jumped:
                dlam = max(0.3 * h, min_step)
            else:
                dlam = 0.3 * h
                if dlam < min_step:
                    if refined and not gave_up:
                        # the refined path cannot be followed (imperfection too small to resolve): go back to
                        # the continuation tolerances and let the path cross the bifurcation (flagged)
                        gave_up = True
                        c_rtol, c_atol, c_tol, c_iter = c_rtol0, c_atol0, c_tol0, 12
                        dlam = min_step
                        notes.append("imperfection not resolved; treated as an exact bifurcation")
                        continue
                    failed = True
                    break
        if failed:
            state, ok = cur, False
            msg = f"continuation stalled at lambda = {lam:.6g} after {attempts} attempts (limit point / snap-through?)"
        else:
            state, _, it, ok, _ = problem.newton(
                1.0, cur, rtol=rtol, atol=atol, tol=tol, max_iter=max_iter, max_correction=np.inf
            )
            n_newton += it
            msg = f"continuation in {n_steps} steps" + ("" if ok else "; final Newton did not converge")
        msg = "; ".join([msg, *notes])

    lam_final = 1.0
    ev = problem.evaluate(lam_final, state, var=False, dense=True, rtol=rtol, atol=atol)
    if ev is None:
        raise RuntimeError("integration failed at the final state")
    r, _, pieces, p_tip, R_tip = ev
    residual = float(np.max(np.abs(r)))
    return ReferenceSolution(
        spec=spec,
        m0=state[0] * problem.Ms,
        converged=bool(ok) and residual < max(1e3 * tol, 1e-9),
        residual=residual,
        tip_position=p_tip * spec.length,
        tip_rotation=_orthonormalize(R_tip[None])[0],
        solve_time=time.perf_counter() - t0,
        continuation_steps=n_steps,
        newton_iterations=n_newton,
        message=msg,
        stable_path=stable_path,
        _pieces=pieces,
        _problem=problem,
        _state=state,
    )
