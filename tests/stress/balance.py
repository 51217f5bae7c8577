"""An independent check of a discrete catheter equilibrium, written from the physics.

Nothing here calls the model's equilibrium, kinematics or rotation code: from a
solution's angles, node positions and frames, and from the catheter
description, the currents and the field alone, it

1. rebuilds the segment kinematics (each segment a constant-curvature arc:
   R_{k+1} = R_k exp(hat theta_k), p_{k+1} = p_k + R_k dz int_0^1 exp(t hat theta_k) e_z dt,
   the integral by composite Gauss-Legendre quadrature) and compares it with
   the solution's positions and frames;
2. lists every load (coil torques (R mu) x B and set weights at their nodes,
   the tube's lumped net weight Delta W at each segment's arc midpoint, the dead
   tip force and couple; a coil set of real length, a section, spreads its
   moment and weight over the segments inside it, each segment's share acting
   at its arc midpoint, the moment in the midpoint frame) and, for each
   segment's cut, sums the moment of the loads distal of it about the cut
   point directly (an O(N^2) double sum, not a recursion);
3. compares that with the elastic moment K (theta - theta_rest) / dz in the
   cut's frame, K the tube's stiffness times a section's stiffness factor and
   theta_rest the rest curvature times dz.

The cut is the scheme's: ``paper`` at the segment's proximal node in its
proximal frame; ``midpoint`` at the segment's arc midpoint in the midpoint
frame R_k exp(hat theta_k / 2), where the segment's own Delta W splits in
halves and the distal half acts at the chord midpoint between the cut and the
distal node.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of a stack of 3-vectors, (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rodrigues(theta: np.ndarray) -> np.ndarray:
    """exp(hat theta) for a stack of rotation vectors, without cancellation near 0."""
    theta = np.asarray(theta, dtype=float)
    phi = np.linalg.norm(theta, axis=-1)
    a = np.sinc(phi / math.pi)  # sin(phi) / phi
    b = 0.5 * np.sinc(phi / (2.0 * math.pi)) ** 2  # (1 - cos phi) / phi^2
    K = skew(theta)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def arc_offsets(theta: np.ndarray, fraction: float) -> np.ndarray:
    """int_0^fraction exp(t hat theta) e_z dt for each segment (local frame, per unit dz), (N, 3)."""
    theta = np.atleast_2d(theta)
    panels = max(1, math.ceil(float(np.max(np.linalg.norm(theta, axis=1), initial=0.0)) * fraction / 0.5))
    edges = np.linspace(0.0, fraction, panels + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    t = (edges[:-1, None] + half[:, None] * (_GL_NODES[None, :] + 1.0)).reshape(-1)  # (P*8,)
    w = (half[:, None] * _GL_WEIGHTS[None, :]).reshape(-1)
    rot = rodrigues(t[None, :, None] * theta[:, None, :])  # (N, P*8, 3, 3)
    return np.einsum("q,nqa->na", w, rot[..., :, 2])


@dataclass(frozen=True)
class Loads:
    """The loads of one case, from the description alone (base frame, SI)."""

    node_moment_local: np.ndarray  # (N+1, 3) A m^2, node frame
    node_force: np.ndarray  # (N+1, 3) N
    node_couple: np.ndarray  # (N+1, 3) N m, dead couples
    segment_force: np.ndarray  # (N, 3) N, Delta W (tube and sections)
    segment_moment_local: np.ndarray  # (N, 3) A m^2, a section's share, midpoint frame
    field: np.ndarray  # (3,) T
    stiffness: np.ndarray  # (N, 3) EI, EI, GJ of each segment
    rest_angles: np.ndarray  # (N, 3) rad


def build_loads(
    description: Mapping[str, Any],
    arc_lengths: np.ndarray,
    currents: Mapping[str, float] | Sequence[float] | np.ndarray,
    field: Sequence[float] | np.ndarray,
) -> Loads:
    """Loads from a catheter description dict (the YAML structure), currents (A, by
    name or in description order) and the field (T)."""
    tube, env = description["catheter"], description["environment"]
    length = float(tube["length"])
    do, di = float(tube["outer_diameter"]), float(tube["inner_diameter"])
    area = math.pi / 4.0 * (do**2 - di**2)
    second = math.pi / 64.0 * (do**4 - di**4)
    e = float(tube["youngs_modulus"])
    g_mod = e / (2.0 * (1.0 + float(tube["poisson_ratio"])))
    gravity = np.asarray(env["gravity"], dtype=float)
    per_length = (float(tube["density"]) - float(env["fluid_density"])) * area * gravity

    names = [c["name"] for s in description["coil_sets"] for c in s["coils"]]
    if isinstance(currents, Mapping):
        amps = {n: float(currents.get(n, 0.0)) for n in names}
    else:
        amps = dict(zip(names, np.asarray(currents, dtype=float).tolist(), strict=True))

    n_nodes = len(arc_lengths)
    lo, hi = arc_lengths[:-1], arc_lengths[1:]
    moment = np.zeros((n_nodes, 3))
    force = np.zeros((n_nodes, 3))
    couple = np.zeros((n_nodes, 3))
    segment_force = np.diff(arc_lengths)[:, None] * per_length[None, :]
    segment_moment = np.zeros((n_nodes - 1, 3))
    factor = np.ones(n_nodes - 1)
    for s in description["coil_sets"]:
        pos = float(s["position"])
        set_moment = np.zeros(3)
        for c in s["coils"]:
            axis = np.asarray(c["axis"], dtype=float)
            set_moment += float(c["turns"]) * float(c["area"]) * amps[c["name"]] * axis / np.linalg.norm(axis)
        section = float(s.get("length", 0.0))
        if section > 0.0:
            share = np.clip(np.minimum(hi, pos) - np.maximum(lo, pos - section), 0.0, None) / section
            segment_moment += share[:, None] * set_moment[None, :]
            segment_force += share[:, None] * (float(s["mass"]) * gravity)[None, :]
            factor[share > 0.0] = float(s.get("stiffness_factor", 1.0))
            continue
        if pos <= 0.0:
            continue  # a set at the clamp loads only the clamp
        k = int(np.argmin(np.abs(arc_lengths - pos)))
        if abs(arc_lengths[k] - pos) > 1e-12 * length:
            raise AssertionError(f"coil set {s['name']!r} at {pos} m is not on a node")
        moment[k] += set_moment
        force[k] += float(s["mass"]) * gravity
    rest = np.zeros((n_nodes - 1, 3))
    pieces = tube.get("rest_curvature") or []
    if len(pieces) == 3 and not isinstance(pieces[0], Mapping):
        pieces = [{"from": 0.0, "to": length, "curvature": pieces}]
    for piece in pieces:
        inside = (lo >= float(piece["from"]) - 1e-12 * length) & (hi <= float(piece["to"]) + 1e-12 * length)
        rest[inside] = np.diff(arc_lengths)[inside, None] * np.asarray(piece["curvature"], dtype=float)[None, :]
    loads = description.get("external_loads") or {}
    force[-1] += np.asarray(loads.get("tip_force", [0.0, 0.0, 0.0]), dtype=float)
    couple[-1] += np.asarray(loads.get("tip_moment", [0.0, 0.0, 0.0]), dtype=float)
    return Loads(
        node_moment_local=moment,
        node_force=force,
        node_couple=couple,
        segment_force=segment_force,
        segment_moment_local=segment_moment,
        field=np.asarray(field, dtype=float),
        stiffness=factor[:, None] * np.array([e * second, e * second, g_mod * 2.0 * second])[None, :],
        rest_angles=rest,
    )


@dataclass(frozen=True)
class Check:
    """Outcome of :func:`check_equilibrium`."""

    position_error: float  # m, max |p_rebuilt - p_solution|
    rotation_error: float  # max |R_rebuilt - R_solution| entry
    residual: np.ndarray  # (N, 3) N m, K theta / dz - M_cut
    scale: float  # N m: sum |mu| |B| + couples + L * forces, or the largest elastic moment

    @property
    def relative_residual(self) -> float:
        return float(np.max(np.abs(self.residual), initial=0.0)) / max(self.scale, 1e-300)


def rebuild_kinematics(theta: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node frames (N+1, 3, 3) and positions (N+1, 3) from the angles, by a plain loop."""
    n = len(theta)
    E = rodrigues(theta)
    offsets = arc_offsets(theta, 1.0) * dz[:, None]
    R = np.empty((n + 1, 3, 3))
    p = np.zeros((n + 1, 3))
    R[0] = np.eye(3)
    for k in range(n):
        p[k + 1] = p[k] + R[k] @ offsets[k]
        R[k + 1] = R[k] @ E[k]
    return R, p


def cut_moments(
    theta: np.ndarray, dz: np.ndarray, R: np.ndarray, p: np.ndarray, loads: Loads, scheme: str
) -> tuple[np.ndarray, float]:
    """Moment at each cut of all loads distal of it, in the cut frame (N, 3); and the load scale (N m)."""
    n = len(theta)
    centre = p[:-1] + np.einsum("kab,kb->ka", R[:-1], arc_offsets(theta, 0.5) * dz[:, None])
    torque = np.cross(np.einsum("kab,kb->ka", R, loads.node_moment_local), loads.field) + loads.node_couple
    R_mid = R[:-1] @ rodrigues(0.5 * theta)
    segment_torque = np.cross(np.einsum("kab,kb->ka", R_mid, loads.segment_moment_local), loads.field)
    W = loads.segment_force
    k = np.arange(n)[:, None]
    node_distal = np.arange(n + 1)[None, :] > k  # nodes k+1..N for every scheme
    if scheme == "paper":
        x_cut, R_cut = p[:-1], R[:-1]
        seg_distal = np.arange(n)[None, :] >= k
        extra = np.zeros((n, 3))
    elif scheme == "midpoint":
        x_cut, R_cut = centre, R_mid
        seg_distal = np.arange(n)[None, :] > k
        quarter = 0.5 * (centre + p[1:])
        extra = np.cross(quarter - x_cut, 0.5 * W) + 0.5 * segment_torque
    else:
        raise ValueError(f"unknown scheme {scheme!r}")
    arm_nodes = p[None, :, :] - x_cut[:, None, :]  # (N, N+1, 3)
    arm_segs = centre[None, :, :] - x_cut[:, None, :]  # (N, N, 3)
    m = (
        np.einsum("kj,kja->ka", node_distal, np.cross(arm_nodes, loads.node_force[None, :, :]))
        + node_distal.astype(float) @ torque
        + np.einsum("kj,kja->ka", seg_distal, np.cross(arm_segs, W[None, :, :]))
        + seg_distal.astype(float) @ segment_torque
        + extra
    )
    length = float(np.sum(dz))
    # |mu| |B| rather than |mu x B|: the torque's size under a small rotation, so that a
    # nearly aligned coil (torque ~ 0) does not make the tolerance vanish. The norms are
    # hypot's, which do not underflow (np.linalg.norm squares: a 1e-191 T field gives 0).
    moments = np.concatenate([loads.node_moment_local, loads.segment_moment_local])
    magnetic = np.sum(np.hypot.reduce(moments, axis=1)) * np.hypot.reduce(loads.field)
    scale = float(
        magnetic
        + np.sum(np.hypot.reduce(loads.node_couple, axis=1))
        + length * (np.sum(np.hypot.reduce(loads.node_force, axis=1)) + np.sum(np.hypot.reduce(W, axis=1)))
    )
    return np.einsum("kba,kb->ka", R_cut, m), scale


def check_equilibrium(
    description: Mapping[str, Any],
    arc_lengths: np.ndarray,
    scheme: str,
    currents: Mapping[str, float] | Sequence[float] | np.ndarray,
    field: Sequence[float] | np.ndarray,
    angles: np.ndarray,
    positions: np.ndarray,
    rotations: np.ndarray,
) -> Check:
    """Check a solution (angles, positions, rotations) of the description under the loads.

    The moment of the loads uses the solution's own ``positions`` and ``rotations``
    (and the rebuilt arc midpoints); the kinematic errors say whether those agree
    with the angles.
    """
    theta = np.asarray(angles, dtype=float)
    dz = np.diff(np.asarray(arc_lengths, dtype=float))
    loads = build_loads(description, np.asarray(arc_lengths, dtype=float), currents, field)
    R_rebuilt, p_rebuilt = rebuild_kinematics(theta, dz)
    R, p = np.asarray(rotations, dtype=float), np.asarray(positions, dtype=float)
    M_cut, load_scale = cut_moments(theta, dz, R, p, loads, scheme)
    elastic = (theta - loads.rest_angles) * loads.stiffness / dz[:, None]
    return Check(
        position_error=float(np.max(np.abs(p_rebuilt - p))),
        rotation_error=float(np.max(np.abs(R_rebuilt - R))),
        residual=elastic - M_cut,
        scale=max(load_scale, float(np.max(np.abs(elastic), initial=0.0))),
    )


def potential_energy(
    description: Mapping[str, Any],
    arc_lengths: np.ndarray,
    currents: Mapping[str, float] | Sequence[float] | np.ndarray,
    field: Sequence[float] | np.ndarray,
    angles: np.ndarray,
) -> float:
    """Potential energy of the discrete rod at ``angles``, J: elastic energy
    sum (theta - theta_rest) K (theta - theta_rest) / (2 dz), minus (R mu) . B of each
    coil set (a section's shares in their midpoint frames), minus the work of the dead
    forces (weights at their nodes and arc midpoints, the tip force).

    Conservative loads only: a dead tip couple (not conservative in 3D) must be zero.
    """
    arc_lengths = np.asarray(arc_lengths, dtype=float)
    loads = build_loads(description, arc_lengths, currents, field)
    if np.any(loads.node_couple):
        raise ValueError("a dead couple has no potential")
    theta = np.asarray(angles, dtype=float).reshape(-1, 3)
    dz = np.diff(arc_lengths)
    R, p = rebuild_kinematics(theta, dz)
    centre = p[:-1] + np.einsum("kab,kb->ka", R[:-1], arc_offsets(theta, 0.5) * dz[:, None])
    bend = theta - loads.rest_angles
    elastic = 0.5 * float(np.sum(bend**2 * loads.stiffness / dz[:, None]))
    R_mid = R[:-1] @ rodrigues(0.5 * theta)
    magnetic = -float(
        np.sum(np.einsum("kab,kb->ka", R, loads.node_moment_local) @ loads.field)
        + np.sum(np.einsum("kab,kb->ka", R_mid, loads.segment_moment_local) @ loads.field)
    )
    work = float(np.sum(loads.node_force * p) + np.sum(loads.segment_force * centre))
    return elastic + magnetic - work


def energy_hessian(energy: Callable[[np.ndarray], float], x: np.ndarray, step: float) -> np.ndarray:
    """Central finite-difference Hessian of ``energy`` at the flat vector ``x``."""
    n = len(x)
    H = np.empty((n, n))
    eye = np.eye(n) * step
    for i in range(n):
        for j in range(i, n):
            f = (
                energy(x + eye[i] + eye[j])
                - energy(x + eye[i] - eye[j])
                - energy(x - eye[i] + eye[j])
                + energy(x - eye[i] - eye[j])
            )
            H[i, j] = H[j, i] = f / (4.0 * step * step)
    return H
