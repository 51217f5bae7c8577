"""Scalar 3-vector and 3x3 arithmetic for the compiled kernels (numba).

Every function writes into an ``out`` array the caller owns, so that the
loops over the segments allocate nothing. ``out`` must not alias an input
unless a docstring says it may.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a x b."""
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    z = a[0] * b[1] - a[1] * b[0]
    out[0], out[1], out[2] = x, y, z


@njit(cache=True, inline="always")
def add_cross(a: np.ndarray, b: np.ndarray, scale: float, out: np.ndarray) -> None:
    """out += scale * (a x b)."""
    out[0] += scale * (a[1] * b[2] - a[2] * b[1])
    out[1] += scale * (a[2] * b[0] - a[0] * b[2])
    out[2] += scale * (a[0] * b[1] - a[1] * b[0])


@njit(cache=True, inline="always")
def matvec(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = A x."""
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]


@njit(cache=True, inline="always")
def matTvec(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = A^T x."""
    for i in range(3):
        out[i] = A[0, i] * x[0] + A[1, i] * x[1] + A[2, i] * x[2]


@njit(cache=True, inline="always")
def matmul(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A B."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True, inline="always")
def add_matmul(A: np.ndarray, B: np.ndarray, scale: float, out: np.ndarray) -> None:
    """out += scale * A B."""
    for i in range(3):
        for j in range(3):
            out[i, j] += scale * (A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j])


@njit(cache=True, inline="always")
def matTmul(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A^T B."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]


@njit(cache=True, inline="always")
def add_hat_hat(a: np.ndarray, b: np.ndarray, scale: float, out: np.ndarray) -> None:
    """out += scale * hat(a) hat(b), with hat(a) hat(b) = b a^T - (a . b) I."""
    ab = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    for i in range(3):
        for j in range(3):
            out[i, j] += scale * b[i] * a[j]
        out[i, i] -= scale * ab


@njit(cache=True, inline="always")
def add_hat_mul(a: np.ndarray, B: np.ndarray, scale: float, out: np.ndarray) -> None:
    """out += scale * hat(a) B (the cross product of ``a`` with each column of B)."""
    for j in range(3):
        out[0, j] += scale * (a[1] * B[2, j] - a[2] * B[1, j])
        out[1, j] += scale * (a[2] * B[0, j] - a[0] * B[2, j])
        out[2, j] += scale * (a[0] * B[1, j] - a[1] * B[0, j])


@njit(cache=True, inline="always")
def inverse(A: np.ndarray, out: np.ndarray) -> float:
    """out = A^-1 by cofactors; returns det(A). With det(A) == 0, ``out`` is undefined."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    if det == 0.0:
        return det
    r = 1.0 / det
    out[0, 0] = c00 * r
    out[1, 0] = c01 * r
    out[2, 0] = c02 * r
    out[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) * r
    out[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) * r
    out[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) * r
    out[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) * r
    out[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) * r
    out[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) * r
    return det


@njit(cache=True, inline="always")
def add_hat(v: np.ndarray, scale: float, out: np.ndarray) -> None:
    """out += scale * hat(v), the skew matrix with hat(v) w = v x w."""
    out[0, 1] -= scale * v[2]
    out[0, 2] += scale * v[1]
    out[1, 0] += scale * v[2]
    out[1, 2] -= scale * v[0]
    out[2, 0] -= scale * v[1]
    out[2, 1] += scale * v[0]
