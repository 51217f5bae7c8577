"""The segment maps of eq. (21)-(23), compiled; quaternions for messages.

A segment of constant curvature ``theta / dz`` (bending theta_x, theta_y and
torsion theta_z, eq. (20)) integrates eq. (21) to the rotation
``exp(hat(theta))`` (Rodrigues, eq. (23)) and the chord
``J_l(theta) e_z dz`` (eq. (22): its translation part
``(I - e^{w phi})(w x v) + w w^T v phi`` equals ``J_l(theta) e_z dz``, with
phi = sqrt(theta_x^2 + theta_y^2 + theta_z^2): the extraction prints 1/sqrt).

Each kernel takes one segment's angles ``theta`` (3,) (rad) and a factor
``s`` (1 for the whole segment, 1/2 for its proximal half) and writes the
map of ``s theta`` into ``out``. With K = hat(s theta):

    exp(K)   = I + a K + b K^2,   J_l = I + b K + c K^2,
    a = sin(phi)/phi,  b = (1 - cos phi)/phi^2,  c = (phi - sin phi)/phi^3,

evaluated from their Taylor series below phi = 0.1 rad, so that straight
segments stay exact to rounding.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_SERIES_BELOW = 1e-2  # phi^2 below which the series are used (phi < 0.1 rad)


@njit(cache=True, inline="always")
def coefficients(phi2: float) -> tuple[float, float, float]:
    """(a, b, c) = (sin(phi)/phi, (1 - cos phi)/phi^2, (phi - sin phi)/phi^3)."""
    if phi2 < _SERIES_BELOW:
        y = phi2
        return (
            1.0 - y / 6.0 * (1.0 - y / 20.0 * (1.0 - y / 42.0)),
            0.5 - y / 24.0 * (1.0 - y / 30.0 * (1.0 - y / 56.0)),
            1.0 / 6.0 - y / 120.0 * (1.0 - y / 42.0 * (1.0 - y / 72.0)),
        )
    phi = math.sqrt(phi2)
    sin = math.sin(phi)
    return sin / phi, (1.0 - math.cos(phi)) / phi2, (phi - sin) / (phi2 * phi)


@njit(cache=True, inline="always")
def derivative_coefficients(phi2: float) -> tuple[float, float]:
    """(b'(phi)/phi, c'(phi)/phi): the derivatives that Jacobians need."""
    if phi2 < _SERIES_BELOW:
        y = phi2
        return (
            -1.0 / 12.0 + y * (1.0 / 180.0 - y * (1.0 / 6720.0 - y / 453600.0)),
            -1.0 / 60.0 + y * (1.0 / 1260.0 - y * (1.0 / 60480.0 - y * 8.0 / 39916800.0)),
        )
    phi = math.sqrt(phi2)
    sin = math.sin(phi)
    one_minus_cos, phi4 = 1.0 - math.cos(phi), phi2 * phi2
    return (phi * sin - 2.0 * one_minus_cos) / phi4, one_minus_cos / phi4 - 3.0 * (phi - sin) / (phi4 * phi)


@njit(cache=True, inline="always")
def _add_series(t0: float, t1: float, t2: float, first: float, second: float, out: np.ndarray) -> None:
    """out = I + first K + second K^2, K = hat(t), K^2 = t t^T - |t|^2 I."""
    tt = t0 * t0 + t1 * t1 + t2 * t2
    out[0, 0] = 1.0 + second * (t0 * t0 - tt)
    out[1, 1] = 1.0 + second * (t1 * t1 - tt)
    out[2, 2] = 1.0 + second * (t2 * t2 - tt)
    out[0, 1] = -first * t2 + second * t0 * t1
    out[1, 0] = first * t2 + second * t0 * t1
    out[0, 2] = first * t1 + second * t0 * t2
    out[2, 0] = -first * t1 + second * t0 * t2
    out[1, 2] = -first * t0 + second * t1 * t2
    out[2, 1] = first * t0 + second * t1 * t2


@njit(cache=True, inline="always")
def segment_map(theta: np.ndarray, s: float, R: np.ndarray, chord: np.ndarray) -> None:
    """Eq. (22)-(23) for ``s theta``: the rotation exp(K) = I + a K + b K^2 of the piece's
    distal frame in its proximal one (Rodrigues, eq. (23)) into ``R``, and the chord of a
    unit-length piece J_l e_z = e_z + b K e_z + c K^2 e_z (eq. (22)) into ``chord``, with
    K e_z = (t1, -t0, 0) and K^2 e_z = (t0 t2, t1 t2, -(t0^2 + t1^2))."""
    t0, t1, t2 = s * theta[0], s * theta[1], s * theta[2]
    a, b, c = coefficients(t0 * t0 + t1 * t1 + t2 * t2)
    _add_series(t0, t1, t2, a, b, R)
    chord[0] = b * t1 + c * t0 * t2
    chord[1] = -b * t0 + c * t1 * t2
    chord[2] = 1.0 - c * (t0 * t0 + t1 * t1)


@njit(cache=True, inline="always")
def segment_map_derivative(theta: np.ndarray, s: float, J_l: np.ndarray, d_chord: np.ndarray) -> None:
    """The derivatives of :func:`segment_map` in t = s theta: the left Jacobian
    J_l = I + b K + c K^2 (it maps d(t) to the rotation increment in the proximal frame)
    into ``J_l``, and d(J_l e_z)/dt into ``d_chord``.

    With e = e_z: d(t x e)/dt = -hat(e), d(t x (t x e))/dt = t e^T + (t . e) I - 2 e t^T,
    and db/dt = (b'/phi) t^T, dc/dt = (c'/phi) t^T.
    """
    t0, t1, t2 = s * theta[0], s * theta[1], s * theta[2]
    phi2 = t0 * t0 + t1 * t1 + t2 * t2
    _, b, c = coefficients(phi2)
    _add_series(t0, t1, t2, b, c, J_l)
    db, dc = derivative_coefficients(phi2)
    # u = db (t x e) + dc (t x (t x e)), the column that multiplies t^T
    u = (db * t1 + dc * t0 * t2, -db * t0 + dc * t1 * t2, -dc * (t0 * t0 + t1 * t1))
    t = (t0, t1, t2)
    for i in range(3):
        for j in range(3):
            d_chord[i, j] = u[i] * t[j]
    for i in range(3):
        d_chord[i, i] += c * t2
        d_chord[i, 2] += c * t[i]
        d_chord[2, i] -= 2.0 * c * t[i]
    # b d(t x e)/dt = -b hat(e_z) = b [[0, 1, 0], [-1, 0, 0], [0, 0, 0]]
    d_chord[0, 1] += b
    d_chord[1, 0] -= b


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of rotation matrices (..., 3, 3), w >= 0.

    Shepperd's method: the largest of the four squared components is taken
    from the diagonal, the others from off-diagonal sums, for full accuracy.
    """
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    candidates = np.stack([trace, m00, m11, m22], axis=-1)
    pick = np.argmax(candidates, axis=-1)
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.sqrt(np.maximum(1.0 + trace, 0.0)) * 2.0  # 4 w
        w_case = np.stack([(r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s, 0.25 * s], axis=-1)
        s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0)) * 2.0  # 4 x
        x_case = np.stack([0.25 * s, (r01 + r10) / s, (r02 + r20) / s, (r21 - r12) / s], axis=-1)
        s = np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 0.0)) * 2.0  # 4 y
        y_case = np.stack([(r01 + r10) / s, 0.25 * s, (r12 + r21) / s, (r02 - r20) / s], axis=-1)
        s = np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 0.0)) * 2.0  # 4 z
        z_case = np.stack([(r02 + r20) / s, (r12 + r21) / s, 0.25 * s, (r10 - r01) / s], axis=-1)
    cases = np.stack([w_case, x_case, y_case, z_case], axis=-2)
    q = np.take_along_axis(cases, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (x, y, z, w), normalised first."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )
