"""Python handles on the compiled kernels: one load case, one equilibrium state,
its Jacobian and its factorisation. No physics here: it is in the kernels of
:mod:`~magcath_ros.model.equilibrium`, :mod:`~magcath_ros.model.jacobian` and
:mod:`~magcath_ros.model.blocksolve`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from magcath_ros.model import blocksolve, jacobian
from magcath_ros.model.equilibrium import Balance, Frames, Rod, evaluate, new_balance, new_frames


@dataclass(frozen=True)
class LoadCase:
    """Currents (A, the model's coil order), field (T, base frame) and the scale of
    the dead loads (weights, tip loads): 1 for the catheter as described."""

    currents: np.ndarray
    field: np.ndarray
    scale: float = 1.0


@dataclass(frozen=True)
class Factorisation:
    """A factorised Jacobian (its blocks, the O(N) factor, the sign of det J, 0 if singular)."""

    blocks: np.ndarray  # (N, 5, 3, 3)
    factor: np.ndarray  # (N, 3, 3, 3)
    sign: int

    @property
    def singular(self) -> bool:
        return self.sign == 0

    def determinant_sign(self) -> int:
        return self.sign

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """J^-1 rhs for rhs of shape (3N,) or (3N, m); least squares if J is singular."""
        n = len(self.blocks)
        columns = rhs.reshape(3 * n, -1)
        out = np.empty_like(columns, dtype=float)
        x = np.empty((n, 3))
        for c in range(columns.shape[1]):
            blocksolve.solve(self.blocks, self.factor, self.sign, np.ascontiguousarray(columns[:, c]).reshape(n, 3), x)
            out[:, c] = x.reshape(-1)
        return out.reshape(rhs.shape)


@dataclass(frozen=True)
class Jacobian:
    """The blocks D, A, H, L, W of d(residual)/d(theta) (:mod:`magcath_ros.model.jacobian`)."""

    blocks: np.ndarray  # (N, 5, 3, 3)

    def dense(self) -> np.ndarray:
        """J as a dense (3N, 3N) matrix, rows and columns (segment, axis)."""
        return jacobian.dense(self.blocks)

    def factor(self) -> Factorisation:
        factor = blocksolve.new_factor(len(self.blocks))
        return Factorisation(self.blocks, factor, blocksolve.factorize(self.blocks, factor))


class Equilibrium:
    """The rod at angles ``theta`` (N, 3) under one load case: frames, balance, residual (N m)."""

    def __init__(self, rod: Rod, theta: np.ndarray, loads: LoadCase) -> None:
        self.rod, self.loads = rod, loads
        self.theta = np.ascontiguousarray(theta, dtype=float)
        n = len(self.theta)
        self.frames: Frames = new_frames(n)
        self.balance: Balance = new_balance(n)
        self.residual_norm, self.elastic_scale = evaluate(
            self.theta, rod, loads.currents, loads.field, loads.scale, self.frames, self.balance
        )

    @property
    def residual(self) -> np.ndarray:
        return self.balance.residual

    @property
    def R_base_node(self) -> np.ndarray:
        return self.frames.R_base_node

    @property
    def p_base_node(self) -> np.ndarray:
        return self.frames.p_base_node

    @cached_property
    def _jacobian(self) -> Jacobian:
        blocks = jacobian.new_blocks(len(self.theta))
        jacobian.jacobian_blocks(
            self.theta,
            self.rod,
            self.loads.currents,
            self.loads.field,
            self.loads.scale,
            self.frames,
            self.balance,
            blocks,
        )
        return Jacobian(blocks)

    def jacobian(self) -> Jacobian:
        """d(residual)/d(theta), exact."""
        return self._jacobian

    def current_sensitivity(self) -> np.ndarray:
        """d(residual)/d(currents), (3N, n_coils), N m / A."""
        n = len(self.theta)
        out = np.empty((n, 3, self.rod.node_moment_per_ampere.shape[2]))
        jacobian.current_sensitivity(self.rod, self.loads.field, self.frames, out)
        return out.reshape(3 * n, -1)

    def tip_sensitivity(self) -> np.ndarray:
        """d(tip position, tip rotation)/d(theta), (6, 3N): m and rad per rad."""
        out = np.empty((6, 3 * len(self.theta)))
        jacobian.tip_sensitivity(self.theta, self.rod.segment_lengths, self.frames, out)
        return out
