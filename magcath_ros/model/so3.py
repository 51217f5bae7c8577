"""Rotation-group helpers for the segment kinematics, eq. (21)-(23).

Every function takes a stack of rotation vectors ``theta`` of shape (..., 3)
(radians) and works on the whole stack at once. Near theta = 0 the
coefficients are evaluated from their Taylor series, so that the results stay
exact to rounding for straight segments.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cached_property

import numpy as np

_SERIES_BELOW = 1e-2  # phi^2 below which the series are used (phi < 0.1 rad)
_EYE = np.eye(3)
_MINUS_HAT_EZ = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # d(theta x e_z)/d(theta)


_HAT_INDEX = np.array([0, 2, 1, 2, 0, 0, 1, 0, 0])
_HAT_SIGN = np.array([0.0, -1.0, 1.0, 1.0, 0.0, -1.0, -1.0, 1.0, 0.0])


def hat(v: np.ndarray) -> np.ndarray:
    """The skew matrix of ``v``: ``hat(v) @ w == cross(v, w)``; shape (..., 3, 3)."""
    v = np.asarray(v)
    return (v[..., _HAT_INDEX] * _HAT_SIGN).reshape((*v.shape[:-1], 3, 3))


def cumulative_product(E: np.ndarray) -> np.ndarray:
    """Frames R_0 = I, R_{k+1} = R_k E_k for a stack E (N, 3, 3): (N+1, 3, 3).

    A Hillis-Steele scan: log2(N) batched products instead of N small ones.
    """
    R = np.empty((len(E) + 1, 3, 3))
    R[0] = _EYE
    R[1:] = E
    step = 1
    while step < len(E):
        R[step + 1 :] = R[1:-step] @ R[step + 1 :]
        step *= 2
    return R


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` over the last axis, several times faster on short stacks."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


_Coefficients = Callable[[np.ndarray], tuple[np.ndarray, ...]]


def _values_exact(phi2: np.ndarray) -> tuple[np.ndarray, ...]:
    phi = np.sqrt(phi2)
    s = np.sin(phi)
    return s / phi, (1.0 - np.cos(phi)) / phi2, (phi - s) / (phi2 * phi)


def _values_series(y: np.ndarray) -> tuple[np.ndarray, ...]:
    return (
        1.0 - y / 6.0 * (1.0 - y / 20.0 * (1.0 - y / 42.0)),
        0.5 - y / 24.0 * (1.0 - y / 30.0 * (1.0 - y / 56.0)),
        1.0 / 6.0 - y / 120.0 * (1.0 - y / 42.0 * (1.0 - y / 72.0)),
    )


def _derivatives_exact(phi2: np.ndarray) -> tuple[np.ndarray, ...]:
    phi = np.sqrt(phi2)
    s = np.sin(phi)
    one_c, x2 = 1.0 - np.cos(phi), phi2 * phi2
    return (phi * s - 2.0 * one_c) / x2, one_c / x2 - 3.0 * (phi - s) / (x2 * phi)


def _derivatives_series(y: np.ndarray) -> tuple[np.ndarray, ...]:
    return (
        -1.0 / 12.0 + y * (1.0 / 180.0 - y * (1.0 / 6720.0 - y / 453600.0)),
        -1.0 / 60.0 + y * (1.0 / 1260.0 - y * (1.0 / 60480.0 - y * 8.0 / 39916800.0)),
    )


def _blend(phi2: np.ndarray, series: _Coefficients, exact: _Coefficients) -> tuple[np.ndarray, ...]:
    """``series`` below ``_SERIES_BELOW``, ``exact`` above, elementwise."""
    small = phi2 < _SERIES_BELOW
    if not small.any():
        return exact(phi2)
    if small.all():
        return series(phi2)
    far = exact(np.where(small, 1.0, phi2))  # keeps the closed forms away from 0
    return tuple(np.where(small, a, b) for a, b in zip(series(phi2), far, strict=True))


class SegmentMaps:
    """exp, left Jacobian and the segment's chord, all for one stack of angles.

    For a segment of constant curvature ``theta / dz`` (bending theta_x,
    theta_y and torsion theta_z, eq. (20)), integrating eq. (21) over the
    segment gives the rotation ``exp(hat(theta))`` (Rodrigues, eq. (23)) and the
    chord ``left_jacobian(theta) @ e_z * dz`` (eq. (22): its translation part
    ``(I - e^{w phi})(w x v) + w w^T v phi`` equals ``J_l(theta) e_z dz``).
    """

    def __init__(self, theta: np.ndarray) -> None:
        self.theta = theta
        self.K = hat(theta)
        self.K2 = self.K @ self.K
        self.phi2 = np.einsum("...i,...i->...", theta, theta)
        # sin(phi)/phi, (1 - cos phi)/phi^2, (phi - sin phi)/phi^3
        self.a, self.b, self.c = _blend(self.phi2, _values_series, _values_exact)

    @cached_property
    def _derivatives(self) -> tuple[np.ndarray, ...]:
        """b'(phi)/phi and c'(phi)/phi, only needed for Jacobians."""
        return _blend(self.phi2, _derivatives_series, _derivatives_exact)

    def rotation(self) -> np.ndarray:
        """exp(hat(theta)) = I + sin(phi)/phi K + (1 - cos phi)/phi^2 K^2, eq. (23)."""
        return _EYE + self.a[..., None, None] * self.K + self.b[..., None, None] * self.K2

    def left_jacobian(self) -> np.ndarray:
        """J_l(theta) = I + b K + c K^2: maps d(theta) to the rotation increment
        in the segment's proximal frame."""
        return _EYE + self.b[..., None, None] * self.K + self.c[..., None, None] * self.K2

    def chord_direction(self) -> np.ndarray:
        """J_l(theta) e_z: the chord of the unit-length segment, proximal frame (eq. (22))."""
        out = self.b[..., None] * self.K[..., :, 2] + self.c[..., None] * self.K2[..., :, 2]
        out[..., 2] += 1.0
        return out

    def chord_direction_derivative(self) -> np.ndarray:
        """d(J_l(theta) e_z)/d(theta), shape (..., 3, 3)."""
        t = self.theta
        t_x_e = self.K[..., :, 2]  # theta x e_z
        t_x_t_x_e = self.K2[..., :, 2]  # theta x (theta x e_z)
        # d(theta x e)/d(theta) = -hat(e); d(theta x (theta x e))/d(theta)
        # = theta e^T + (theta . e) I - 2 e theta^T, with e = e_z.
        b = self.b[..., None, None]
        c = self.c[..., None, None]
        db, dc = self._derivatives
        out = (db[..., None, None] * t_x_e[..., :, None] + dc[..., None, None] * t_x_t_x_e[..., :, None]) * t[
            ..., None, :
        ]
        out += (c * t[..., 2, None, None]) * _EYE
        out[..., :, 2] += self.c[..., None] * t
        out[..., 2, :] -= 2.0 * self.c[..., None] * t
        out += b * _MINUS_HAT_EZ
        return out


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
