"""The tip's sensitivity to the coil currents at an equilibrium, compiled.

Implicit differentiation of the equilibrium r(theta, i) = 0 (eq. (20)):
d(theta)/d(i) = -(dr/d theta)^-1 dr/di, then the tip's kinematics
d(tip)/d(theta). This is the Jacobian from coil currents to tip pose that Liu
et al. (IEEE/ASME TMech 2017) invert for the inverse kinematics.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from magcath_ros.model import blocksolve
from magcath_ros.model.equilibrium import LoadCase, Rod, evaluate, new_balance, new_frames
from magcath_ros.model.jacobian import current_sensitivity, jacobian_blocks, new_blocks, tip_sensitivity


@njit(cache=True)
def tip_jacobian(theta: np.ndarray, rod: Rod, currents: np.ndarray, field: np.ndarray) -> np.ndarray:
    """d(tip position; tip rotation)/d(currents) at the equilibrium ``theta``, (6, n_coils):
    rows 0-2 in m/A, rows 3-5 the base-frame rotation in rad/A."""
    n = len(theta)
    n_coils = len(currents)
    frames, state = new_frames(n), new_balance(n)
    loads = LoadCase(currents, field, 1.0)
    evaluate(theta, rod, loads, frames, state)
    blocks, factor = new_blocks(n), blocksolve.new_factor(n)
    jacobian_blocks(theta, rod, loads, frames, state, blocks)
    sign = blocksolve.factorize(blocks, factor)
    dr_di = np.empty((n, 3, n_coils))
    current_sensitivity(rod, field, frames, dr_di)
    dtip_dtheta = np.empty((6, 3 * n))
    tip_sensitivity(theta, rod.segment_lengths, frames, dtip_dtheta)
    column = np.empty((n, 3))
    dtheta = np.empty((n, 3))
    out = np.zeros((6, n_coils))
    for c in range(n_coils):
        column[:, :] = dr_di[:, :, c]
        blocksolve.solve(blocks, factor, sign, column, dtheta)
        for r in range(6):
            total = 0.0
            for k in range(n):
                for i in range(3):
                    total += dtip_dtheta[r, 3 * k + i] * dtheta[k, i]
            out[r, c] = -total
    return out


def current_sensitivity_of(rod: Rod, theta: np.ndarray, loads: LoadCase) -> np.ndarray:
    """d(residual)/d(currents) (N, 3, n_coils), N m / A, of the balance at angles ``theta``
    under ``loads`` (the residual is linear in the currents)."""
    n = len(theta)
    frames, state = new_frames(n), new_balance(n)
    evaluate(theta, rod, loads, frames, state)
    out = np.empty((n, 3, rod.node_moment_per_ampere.shape[2]))
    current_sensitivity(rod, np.asarray(loads.field, dtype=float), frames, out)
    return out
