"""The discrete equilibrium: residual of eq. (20) under the loads of eq. (3)-(12),
and its exact Jacobian.

Unknowns are the segment angles ``theta`` (N, 3): theta_x, theta_y (bending)
and theta_z (torsion) of each segment, eq. (20). For given angles the segment
frames follow from eq. (21)-(23); the internal moment at each segment's cut is
the moment of every load distal of the cut, which is what the tip-to-base
recursion (3)-(12) computes frame by frame. We sum it in the base frame with
cumulative sums from the tip instead, which is the same algebra (every force is
a dead load) in O(N) vectorised work, then rotate it into the cut's frame.

The residual, in N m, is ``C X - S M`` of eq. (20) divided through by S,
i.e. ``K theta / dz - M_cut`` with K = S^-1 C dz the segment stiffness.

Two schemes choose the cut:

``paper``
    The published discretisation: the moment at each segment's proximal end
    (frame K in eq. (9)-(10)) bends the whole segment. First order in 1/N.
``midpoint``
    Our higher-order scheme (not in the paper): the moment at the segment's
    arc midpoint, in the midpoint frame, bends the segment. The segment's own
    Delta W splits in halves about the cut; the distal half acts at the chord
    midpoint between the cut and the distal node. Second order in 1/N.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from magcath_ros.model.discretisation import LoadLayout
from magcath_ros.model.jacobian import JacobianBlocks
from magcath_ros.model.so3 import SegmentMaps, cross, cumulative_product, hat

SCHEMES = ("midpoint", "paper")


@dataclass(frozen=True)
class Loads:
    """The loads of one solve, all in the base frame.

    ``node_moment`` is each node's magnetic moment in its own frame (A m^2),
    the currents already applied; the torque is (R mu) x B, eq. (4), (12).
    """

    node_moment: np.ndarray  # (N+1, 3) A m^2, node frame
    field: np.ndarray  # (3,) T
    node_force: np.ndarray  # (N+1, 3) N: coil-set weights, tip force at node N
    node_couple: np.ndarray  # (N+1, 3) N m: dead couples (tip moment at node N)
    segment_force: np.ndarray  # (N, 3) N: Delta W per segment
    has_distributed: bool

    @staticmethod
    def build(layout: LoadLayout, currents: np.ndarray, field: np.ndarray, scale: float = 1.0) -> Loads:
        """Loads for ``currents`` (A) in ``field`` (T), with dead loads times ``scale``."""
        node_force = scale * layout.node_weight
        node_couple = np.zeros_like(node_force)
        node_force[-1] += scale * layout.tip_force
        node_couple[-1] += scale * layout.tip_moment
        return Loads(
            node_moment=layout.node_moment_per_ampere @ currents,
            field=np.asarray(field, dtype=float),
            node_force=node_force,
            node_couple=node_couple,
            segment_force=scale * layout.segment_weight,
            has_distributed=layout.has_distributed and scale != 0.0,
        )

    def moment_scale(self, length: float) -> float:
        """A typical load moment, N m, for relative tolerances."""
        magnetic = np.abs(self.node_moment).sum() * np.abs(self.field).sum()
        dead = np.abs(self.node_couple).sum() + length * (
            np.abs(self.node_force).sum() + np.abs(self.segment_force).sum()
        )
        return float(magnetic + dead)


def _from_tip(x: np.ndarray) -> np.ndarray:
    """out[k] = sum_{j >= k} x[j], with one more entry out[len(x)] = 0.

    Node sums (N+1 nodes) thus have N+2 entries and ``[1:-1]`` picks, for
    segment k, the nodes k+1..N distal of it; segment sums have N+1 entries.
    """
    out = np.zeros((len(x) + 1, *x.shape[1:]))
    out[:-1] = np.cumsum(x[::-1], axis=0)[::-1]
    return out


def _block_columns(blocks: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (3, 3N): blocks side by side."""
    return blocks.transpose(1, 0, 2).reshape(3, -1)


class Kinematics:
    """Frames and points of the segments for one set of angles, eq. (21)-(23).

    Independent of the loads, so that a warm start under new loads reuses the
    last equilibrium's.
    """

    def __init__(self, theta: np.ndarray, dz: np.ndarray, scheme: str) -> None:
        self.theta = theta
        n = len(theta)
        # One stack for the whole segments and their proximal halves.
        both = SegmentMaps(np.concatenate([theta, 0.5 * theta]))
        rotations, chords = both.rotation(), both.chord_direction()
        self.maps = both
        # Frames of the segment ends: R_{k+1} = R_k exp(hat(theta_k)).
        R = cumulative_product(rotations[:n])
        R_prox = R[:-1]
        chord = np.einsum("kab,kb->ka", R_prox, chords[:n]) * dz[:, None]
        p = np.zeros((n + 1, 3))
        np.cumsum(chord, axis=0, out=p[1:])
        self.R_base_node, self.p_base_node = R, p
        # Segment centres (arc midpoints): where Delta W acts, and the midpoint cut.
        self.p_base_mid = p[:-1] + np.einsum("kab,kb->ka", R_prox, chords[n:]) * (0.5 * dz)[:, None]
        if scheme == "paper":
            self.x_cut, self.R_cut = p[:-1], R_prox
            self.p_quarter = None
        else:
            self.x_cut, self.R_cut = self.p_base_mid, R_prox @ rotations[n:]
            self.p_quarter = 0.5 * (self.p_base_mid + p[1:])


class Equilibrium:
    """State of the discrete rod at one set of angles, under one set of loads."""

    def __init__(
        self,
        theta: np.ndarray,
        loads: Loads,
        dz: np.ndarray,
        stiffness: np.ndarray,
        scheme: str,
        kinematics: Kinematics | None = None,
    ) -> None:
        self.theta, self.loads, self.dz, self.scheme = theta, loads, dz, scheme
        n = len(theta)
        self.kinematics = kin = kinematics if kinematics is not None else Kinematics(theta, dz, scheme)
        self.maps, self.R_base_node, self.p_base_node = kin.maps, kin.R_base_node, kin.p_base_node
        self.p_base_mid, self.x_cut, self.R_cut, self.p_quarter = kin.p_base_mid, kin.x_cut, kin.R_cut, kin.p_quarter
        R, p = kin.R_base_node, kin.p_base_node

        # Loads at nodes: torque (R mu) x B, eq. (4), (12), plus dead couples and forces.
        f = loads.node_force
        self.a_base = np.einsum("kab,kb->ka", R, loads.node_moment)
        torque = cross(self.a_base, loads.field) + loads.node_couple
        self.NF = _from_tip(f)
        self.NM = _from_tip(torque + cross(p, f))
        W = loads.segment_force
        if loads.has_distributed:
            self.SF = _from_tip(W)
            self.SM = _from_tip(cross(self.p_base_mid, W))
        else:
            self.SF = self.SM = np.zeros((n + 1, 3))

        # The loads distal of each segment's cut, and their moment about it.
        if scheme == "paper":
            self.F_distal = self.NF[1:-1] + self.SF[:-1]
            M_origin = self.NM[1:-1] + self.SM[:-1]
        else:
            self.F_distal = self.NF[1:-1] + self.SF[1:] + 0.5 * W
            M_origin = self.NM[1:-1] + self.SM[1:] + cross(self.p_quarter, 0.5 * W)
        self.m_cut = M_origin - cross(self.x_cut, self.F_distal)  # base frame
        self.M_cut = np.einsum("kba,kb->ka", self.R_cut, self.m_cut)  # cut frame
        self.stiffness = stiffness
        self.residual = (theta @ stiffness.T) / dz[:, None] - self.M_cut  # (N, 3) N m

    @cached_property
    def residual_norm(self) -> float:
        return float(np.max(np.abs(self.residual))) if self.residual.size else 0.0

    @cached_property
    def elastic_scale(self) -> float:
        """Largest elastic moment K theta / dz, N m."""
        return float(np.max(np.abs(self.M_cut))) if self.M_cut.size else 0.0

    def rotation_sensitivity(self) -> np.ndarray:
        """W_j: the base-frame rotation of everything distal of node j+1 per
        d(theta_j), (N, 3, 3)."""
        return self.R_base_node[:-1] @ self.maps.left_jacobian()[: len(self.theta)]

    def jacobian(self) -> JacobianBlocks:
        """d(residual)/d(theta), exact, in the semiseparable form of
        :mod:`magcath_ros.model.jacobian`.

        Varying theta_j turns everything distal of node j+1 rigidly by
        omega = W_j d(theta_j) about node j+1 and moves node j+1 by P_j d(theta_j).
        A cut proximal of segment j sees its distal loads move (block -R_cut_k^T H_j);
        a cut distal of it turns with them (block -L_k W_j).
        """
        n = len(self.theta)
        loads, p, R = self.loads, self.p_base_node, self.R_base_node
        W = loads.segment_force
        jl = self.maps.left_jacobian()
        Wj = R[:-1] @ jl[:n]
        dchord = self.maps.chord_direction_derivative()
        Pj = R[:-1] @ dchord[:n] * self.dz[:, None, None]
        Cj = R[:-1] @ dchord[n:] * (0.25 * self.dz)[:, None, None]
        B_hat = hat(loads.field)

        NA = _from_tip(self.a_base)
        NFR = _from_tip(hat(loads.node_force) @ hat(p))
        SFR = _from_tip(hat(W) @ hat(self.p_base_mid)) if loads.has_distributed else np.zeros((n + 1, 3, 3))
        # Loads distal of node j+1 (nodes >= j+1, segments >= j+1), pivot p_{j+1}.
        F_E = self.NF[1:-1] + self.SF[1:]
        F_E_hat = hat(F_E)
        G = B_hat @ hat(NA[1:-1]) + NFR[1:-1] + SFR[1:] - F_E_hat @ hat(p[1:])
        H = G @ Wj - F_E_hat @ Pj
        if loads.has_distributed:
            H = H - hat(W) @ Cj  # segment j's own Delta W at its moving centre

        # Loads distal of the cut of segment k, turning with it when k > j.
        if self.scheme == "paper":
            FR_D = NFR[1:-1] + SFR[:-1]
        else:
            FR_D = NFR[1:-1] + SFR[1:] + hat(0.5 * W) @ hat(self.p_quarter)
        R_cut_T = self.R_cut.transpose(0, 2, 1)
        L = R_cut_T @ (B_hat @ hat(NA[1:-1]) + FR_D - hat(self.F_distal) @ hat(self.x_cut) + hat(self.m_cut))

        if self.scheme == "paper":
            diag = -R_cut_T @ H
        else:
            # The cut itself moves with theta_k: centre by C_k, frame by W_mid.
            W_mid = 0.5 * R[:-1] @ jl[n:]
            dm = G @ Wj - F_E_hat @ Pj + hat(self.F_distal) @ Cj
            if loads.has_distributed:
                dm = dm - 0.5 * hat(0.5 * W) @ (Cj + Pj)  # half Delta W at the moving chord midpoint
            diag = -R_cut_T @ (dm + hat(self.m_cut) @ W_mid)
        diag = diag + self.stiffness[None, :, :] / self.dz[:, None, None]
        return JacobianBlocks(D=diag, A=R_cut_T, H=H, L=L, W=Wj)

    def current_sensitivity(self, moment_per_ampere: np.ndarray) -> np.ndarray:
        """d(residual)/d(currents), (3N, n_coils): the residual is linear in them.

        ``moment_per_ampere`` is the layout's (N+1, 3, n_coils) node-frame map.
        """
        RM = self.R_base_node @ moment_per_ampere  # (N+1, 3, n)
        distal = _from_tip(RM)[1:-1]  # nodes >= k+1 for each segment k
        # M_cut = R_cut^T (sum (R mu) x B + ...) and (R mu) x B = -hat(B) R mu.
        d = self.R_cut.transpose(0, 2, 1) @ hat(self.loads.field) @ distal
        return d.reshape(-1, moment_per_ampere.shape[2])

    def tip_sensitivity(self) -> np.ndarray:
        """d(tip position, tip rotation)/d(theta), (6, 3N): rows 0-2 the tip's
        displacement (m), rows 3-5 its base-frame rotation (rad)."""
        n = len(self.theta)
        R, p = self.R_base_node, self.p_base_node
        Wj = self.rotation_sensitivity()
        Pj = R[:-1] @ self.maps.chord_direction_derivative()[:n] * self.dz[:, None, None]
        arm = hat(p[-1][None, :] - p[1:])
        dp = -arm @ Wj + Pj  # omega x (p_tip - p_{j+1}) + d p_{j+1}
        out = np.empty((6, 3 * n))
        out[:3] = _block_columns(dp)
        out[3:] = _block_columns(Wj)
        return out
