"""Solving J x = b in O(N) for the semiseparable equilibrium Jacobian, compiled.

With the blocks of :mod:`magcath_ros.model.jacobian`, ``J x = b`` reads

    D_k x_k - A_k w_{k+1} - L_k v_k = b_k,
    w_k = H_k x_k + w_{k+1},  w_N = 0    (the change of the loads distal of node k),
    v_{k+1} = v_k + W_k x_k,  v_0 = 0    (the change of segment k+1's orientation),

the linearised rod as a two-point boundary value problem, clamped at the base
and free at the tip. A sweep from the clamp carries v_k = P_k w_k + q_k, so

    S_k = D_k - L_k P_k H_k,         X_k = S_k^-1 (A_k + L_k P_k),
    G_k = P_k H_k + W_k,             P_{k+1} = P_k + G_k X_k,   P_0 = 0,
    y_k = S_k^-1 (b_k + L_k q_k),    q_{k+1} = q_k + G_k y_k,   q_0 = 0,

and a sweep back from the tip gives x_k = X_k w_{k+1} + y_k. This is the block
LU factorisation of J in the order of the segments (S_k are its pivots, the
Schur complements of the leading blocks), so det J = prod det S_k: its sign,
against the unloaded catheter's, tells a stable equilibrium from one past a
fold. A singular pivot (det S_k = 0) falls back to a dense least-squares solve.

The factor is an (N, 3, 3, 3) array holding S_k^-1, X_k and G_k; ``solve``
also reads H_k and L_k from the blocks. About 200 flops per segment.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from magcath_ros.model import linalg3 as la
from magcath_ros.model.jacobian import A, D, H, L, W, dense

S_INV, X, G = 0, 1, 2


@njit(cache=True)
def new_factor(n: int) -> np.ndarray:
    return np.empty((n, 3, 3, 3))


@njit(cache=True)
def factorize(blocks: np.ndarray, factor: np.ndarray) -> int:
    """Factor J (its ``blocks``) into ``factor``; returns the sign of det J, 0 if singular."""
    n = blocks.shape[0]
    P = np.zeros((3, 3))
    PH = np.empty((3, 3))
    S = np.empty((3, 3))
    M = np.empty((3, 3))
    sign = 1
    for k in range(n):
        la.matmul(P, blocks[k, H], PH)
        S[:, :] = blocks[k, D]
        la.add_matmul(blocks[k, L], PH, -1.0, S)
        det = la.inverse(S, factor[k, S_INV])
        if not (det != 0.0 and np.isfinite(det)):
            return 0
        if det < 0.0:
            sign = -sign
        M[:, :] = blocks[k, A]
        la.add_matmul(blocks[k, L], P, 1.0, M)
        la.matmul(factor[k, S_INV], M, factor[k, X])
        factor[k, G][:, :] = PH
        factor[k, G] += blocks[k, W]
        la.add_matmul(factor[k, G], factor[k, X], 1.0, P)
    return sign


@njit(cache=True)
def solve(blocks: np.ndarray, factor: np.ndarray, sign: int, rhs: np.ndarray, out: np.ndarray) -> None:
    """out = J^-1 rhs, both (N, 3); least squares when ``sign`` says J is singular. ``out`` may be ``rhs``."""
    n = blocks.shape[0]
    if sign == 0:
        x = np.linalg.lstsq(dense(blocks), rhs.copy().reshape(-1), rcond=-1.0)[0]
        out[:, :] = x.reshape(n, 3)
        return
    q = np.zeros(3)
    t = np.empty(3)
    for k in range(n):
        la.matvec(blocks[k, L], q, t)
        for i in range(3):
            t[i] += rhs[k, i]
        la.matvec(factor[k, S_INV], t, out[k])  # y_k
        la.matvec(factor[k, G], out[k], t)
        for i in range(3):
            q[i] += t[i]
    w = np.zeros(3)
    for k in range(n - 1, -1, -1):
        la.matvec(factor[k, X], w, t)
        for i in range(3):
            out[k, i] += t[i]  # x_k = X_k w_{k+1} + y_k
        la.matvec(blocks[k, H], out[k], t)
        for i in range(3):
            w[i] += t[i]
