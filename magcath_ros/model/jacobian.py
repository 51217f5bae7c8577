"""The equilibrium Jacobian in its semiseparable form, solved in O(N).

The exact Jacobian of the discrete equilibrium (see
:meth:`Equilibrium.jacobian_blocks`) has the block structure

    J[k, k] = D_k,   J[k, j] = -A_k H_j  (k < j),   J[k, j] = -L_k W_j  (k > j),

because varying theta_j turns and shifts everything distal of segment j
rigidly. With the auxiliary sums u_k = sum_{j>k} H_j x_j (the change of the
distal loads' moment) and v_k = sum_{j<k} W_j x_j (the change of segment k's
orientation), ``J x = b`` becomes the block-tridiagonal system

    D_k x_k - A_k u_k - L_k v_k = b_k,
    u_k - u_{k+1} - H_{k+1} x_{k+1} = 0,    u_{N-1} = 0,
    v_k - v_{k-1} - W_{k-1} x_{k-1} = 0,    v_0 = 0,

the linearised rod as a two-point boundary value problem. It is factorised by
LAPACK's banded LU (``gbtrf``) in O(N) work, single-threaded, and the factors
are reused for chord steps and for sensitivities.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import lapack


@lru_cache(maxsize=32)
def _pattern(n: int) -> tuple[np.ndarray, int, int]:
    """Where every stored entry goes in LAPACK's band storage (a flat index, in the
    order :class:`BandedFactor` lists the values) and the band widths (kl, ku),
    for N = ``n`` segments.

    Unknowns and equations of segment k sit at 9k + (0..2: x, 3..5: u, 6..8: v).
    """
    k = np.arange(n)
    i3 = np.arange(3)
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []

    def block(row_block: np.ndarray, row_off: int, col_block: np.ndarray, col_off: int, full: bool) -> None:
        if full:  # a 3x3 block
            r = 9 * row_block[:, None, None] + row_off + i3[None, :, None]
            c = 9 * col_block[:, None, None] + col_off + i3[None, None, :]
            r, c = np.broadcast_arrays(r, c)
        else:  # the diagonal of a 3x3 block (a multiple of I)
            r = 9 * row_block[:, None] + row_off + i3[None, :]
            c = 9 * col_block[:, None] + col_off + i3[None, :]
        rows.append(r.reshape(-1))
        cols.append(c.reshape(-1))

    block(k, 0, k, 0, True)  # D_k
    block(k, 0, k, 3, True)  # -A_k
    block(k, 0, k, 6, True)  # -L_k
    block(k, 3, k, 3, False)  # I u_k
    block(k[:-1], 3, k[:-1] + 1, 3, False)  # -I u_{k+1}
    block(k[:-1], 3, k[:-1] + 1, 0, True)  # -H_{k+1}
    block(k, 6, k, 6, False)  # I v_k
    block(k[1:], 6, k[1:] - 1, 6, False)  # -I v_{k-1}
    block(k[1:], 6, k[1:] - 1, 0, True)  # -W_{k-1}
    row, col = np.concatenate(rows), np.concatenate(cols)
    kl = int(np.max(row - col))
    ku = int(np.max(col - row))
    # Flat index of each entry in LAPACK's band storage ab[kl + ku + row - col, col].
    flat = (kl + ku + row - col) * (9 * n) + col
    return flat, kl, ku


@dataclass(frozen=True)
class JacobianBlocks:
    """The blocks of J (each (N, 3, 3)); see the module docstring."""

    D: np.ndarray
    A: np.ndarray
    H: np.ndarray
    L: np.ndarray
    W: np.ndarray

    @property
    def segments(self) -> int:
        return len(self.D)

    def dense(self) -> np.ndarray:
        """J as a dense (3N, 3N) matrix, rows and columns (segment, axis)."""
        n = self.segments
        upper = self.A.reshape(-1, 3) @ self.H.transpose(1, 0, 2).reshape(3, -1)
        lower = self.L.reshape(-1, 3) @ self.W.transpose(1, 0, 2).reshape(3, -1)
        block = np.arange(3 * n) // 3
        J = -np.where(block[:, None] < block[None, :], upper, 0.0)
        J -= np.where(block[:, None] > block[None, :], lower, 0.0)
        idx = np.arange(n)
        J.reshape(n, 3, n, 3)[idx, :, idx, :] = self.D
        return J

    def factor(self) -> BandedFactor:
        return BandedFactor(self)


class BandedFactor:
    """LU factors of the block-tridiagonal form of J; ``solve`` applies J^-1."""

    def __init__(self, blocks: JacobianBlocks) -> None:
        n = blocks.segments
        self.blocks = blocks
        flat, kl, ku = _pattern(n)
        # The auxiliary equations are scaled to the size of the elastic blocks,
        # so that partial pivoting compares like with like.
        s = float(np.abs(blocks.D.diagonal(axis1=1, axis2=2)).mean()) or 1.0
        eye = np.full((n, 3), s)
        values = np.concatenate(
            [
                blocks.D.reshape(-1),
                -blocks.A.reshape(-1),
                -blocks.L.reshape(-1),
                eye.reshape(-1),
                -eye[1:].reshape(-1),
                -s * blocks.H[1:].reshape(-1),
                eye.reshape(-1),
                -eye[1:].reshape(-1),
                -s * blocks.W[:-1].reshape(-1),
            ]
        )
        ab = np.zeros((2 * kl + ku + 1, 9 * n))
        ab.reshape(-1)[flat] = values
        self.kl, self.ku = kl, ku
        self.lu, self.piv, info = lapack.dgbtrf(ab, kl, ku, overwrite_ab=True)
        finite = bool(np.all(np.isfinite(self.lu[kl + ku])))  # U's diagonal: a NaN entry spreads into the later pivots
        self.singular = info != 0 or not finite

    def determinant_sign(self) -> int:
        """The sign of det(J) (0 if singular), from the LU factors.

        The auxiliary equations contribute a positive factor (they are
        triangular with the positive scale s on the diagonal), so this is the
        sign of det(J) itself: a change of it along a load path marks a fold
        or a bifurcation, where the equilibrium turns unstable.
        """
        if self.singular:
            return 0
        diagonal = self.lu[self.kl + self.ku]
        swaps = int(np.count_nonzero(self.piv != np.arange(len(self.piv))))
        negative = int(np.count_nonzero(diagonal < 0.0))
        return -1 if (swaps + negative) % 2 else 1

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """J^-1 rhs for rhs of shape (3N,) or (3N, m); least squares if J is singular."""
        n = self.blocks.segments
        if self.singular:
            return np.linalg.lstsq(self.blocks.dense(), rhs, rcond=None)[0]
        full = np.zeros((9 * n, *rhs.shape[1:]))
        full.reshape((n, 9, *rhs.shape[1:]))[:, :3] = rhs.reshape((n, 3, *rhs.shape[1:]))
        x, info = lapack.dgbtrs(self.lu, self.kl, self.ku, full, self.piv)
        if info != 0:
            raise RuntimeError(f"dgbtrs failed with info={info}")  # an argument error: a bug here
        return x.reshape((n, 9, *rhs.shape[1:]))[:, :3].reshape(rhs.shape)
