"""Leaving an unstable straight equilibrium, as the real catheter does.

A straight catheter with a coil anti-aligned with the field, or under a
compressive tip load beyond buckling, is an equilibrium that the load path
never leaves by symmetry, and its instabilities come in pairs (both bending
planes at once), which the determinant's sign does not see. Where that can
happen, the eigenvalues of the Jacobian decide, and an unstable equilibrium is
kicked along its unstable mode and relaxed to a stable one.
"""

from __future__ import annotations

import numpy as np

from magcath_ros.model.continuation import LoadPath, Outcome
from magcath_ros.model.equilibrium import PAPER
from magcath_ros.model.newton import TINY_TURN
from magcath_ros.model.state import Equilibrium, LoadCase

# The kick (rad, largest segment angle) along the unstable mode.
KICK = 1e-3


def may_buckle_straight(path: LoadPath, outcome: Outcome, currents: np.ndarray, field: np.ndarray) -> bool:
    """Whether the outcome is (nearly) at rest under loads that could make that
    unstable: a coil moment against the field, or a compressive force at a cut."""
    rod = path.rod
    if np.abs(outcome.theta - rod.rest_angles).sum() > TINY_TURN:
        return False
    frames = outcome.run.frames
    R_cut = frames.R_base_node[:-1] if rod.scheme == PAPER else frames.R_base_mid
    node_moment = frames.R_base_node @ (rod.node_moment_per_ampere @ currents)[..., None]
    segment_moment = frames.R_base_mid @ (rod.segment_moment_per_ampere @ currents)[..., None]
    moments = np.concatenate([node_moment[..., 0], segment_moment[..., 0]])
    anti_aligned = moments @ field < 0.0
    compressed = np.einsum("ka,ka->k", outcome.run.balance.force_cut, R_cut[:, :, 2]) < 0.0
    return bool(anti_aligned.any() or compressed.any())


def leave_unstable_straight(
    path: LoadPath, outcome: Outcome, currents: np.ndarray, field: np.ndarray, budget: int
) -> tuple[Outcome, bool, bool]:
    """(outcome, stable, buckled): if the equilibrium of ``outcome`` has an
    eigenvalue of negative real part, the real catheter leaves it (buckles, or
    a coil flips) at the least imperfection: kick it along that mode and follow
    its motion (:meth:`LoadPath.relax`) to a stable equilibrium. The returned
    outcome is the new one when ``buckled``."""
    rest = path.rod.rest_angles
    loads = LoadCase(currents, field)
    eigenvalues, vectors = np.linalg.eig(Equilibrium(path.rod, outcome.theta, loads).jacobian().dense())
    worst = int(np.argmin(eigenvalues.real))
    if eigenvalues.real[worst] >= 0.0:
        return outcome, True, False
    mode = vectors[:, worst].real.reshape(-1, 3)
    kick = KICK * mode / max(float(np.abs(mode).max()), 1e-300)
    relaxed = path.relax(outcome.theta + kick, currents, field, budget)
    if relaxed.converged and relaxed.stable and np.abs(relaxed.theta - rest).sum() > TINY_TURN:
        return relaxed, True, True
    return outcome, False, False
