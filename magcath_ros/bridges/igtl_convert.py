"""Between the package's frames and units (m, the catheter base frame) and OpenIGTLink's
(mm, the patient's RAS frame), through one rigid ``registration``; no ROS, no sockets.

The base frame is the clamp's (``msg_config/prototype.yaml``): z along the clamped
catheter from base to tip, gravity along +z (the catheter hangs from the clamp), x
against the scanner's field. OpenIGTLink and 3D Slicer speak millimetres in the
patient's RAS frame (x to the Right, y Anterior, z Superior); an IMAGE may say LPS
instead, which is RAS with x and y negated.

``T_ras_base`` is the registration: a 4 x 4 rigid transform (rotation, translation in
mm) taking a base-frame point, in mm, to RAS: ``p_ras = R_ras_base p_base + t_ras``.

An OpenIGTLink IMAGE's ``ijk_to_world`` matrix (pyigtl's ``ijk_to_world_matrix``, mm)
has the voxel index axes as columns: column 0 is the step from one column of pixels to
the next (index i, the fastest in memory), column 1 from one row to the next (j),
column 2 from one slice to the next (k), column 3 the centre of voxel (0, 0, 0). A
slice is one k. The slice's mapping (the ``mri/slice_plan`` wire format,
:class:`magcath_ros.imaging.slices.Slice`) places pixel (row r, column c) at
``origin + r * pixel_spacing[0] * row_direction + c * pixel_spacing[1] * column_direction``:
``row_direction`` is the step to the next row (IGTL's j axis), ``column_direction`` the
step to the next column (its i axis), ``pixel_spacing`` is (between rows, between
columns). This is not DICOM's naming, where the "row direction" runs along a row.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

MM_PER_M = 1000.0
_RIGID_TOLERANCE = 1e-4  # |R^T R - I| and |det R - 1| allowed of a rigid rotation
_RAS_OF_LPS = np.diag([-1.0, -1.0, 1.0])

#: Device names or message types that look like an attempt to set coil currents.
_CURRENT_LIKE = re.compile(r"current|coil|amplifier|ampere", re.IGNORECASE)
_CURRENT_LIKE_TYPES = frozenset({"NDARRAY", "SENSOR", "COMMAND"})


def _rotation_is_rigid(rotation: np.ndarray) -> bool:
    return bool(
        np.allclose(rotation.T @ rotation, np.eye(3), atol=_RIGID_TOLERANCE)
        and abs(np.linalg.det(rotation) - 1.0) < _RIGID_TOLERANCE
    )


@dataclass(frozen=True)
class Registration:
    """The rigid transform from the base frame to RAS (``T_ras_base``, translation in mm)."""

    T_ras_base: np.ndarray

    @classmethod
    def from_values(cls, values: Any, name: str = "registration") -> Registration:
        """From 16 numbers, row by row (a ROS double array); ``ValueError`` naming ``name``
        for a wrong count, a non-finite value, a last row other than (0, 0, 0, 1) or a
        rotation that is not rigid."""
        matrix = np.asarray(values, dtype=float)
        if matrix.size != 16:
            raise ValueError(f"{name} must have 16 values (a 4 x 4 matrix, row by row), not {matrix.size}")
        matrix = matrix.reshape(4, 4)
        if not np.all(np.isfinite(matrix)):
            raise ValueError(f"{name} has non-finite values: {matrix.tolist()}")
        if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"{name}'s last row must be 0, 0, 0, 1, not {matrix[3].tolist()}")
        if not _rotation_is_rigid(matrix[:3, :3]):
            raise ValueError(f"{name}'s rotation is not rigid (orthonormal, determinant 1): {matrix[:3, :3].tolist()}")
        matrix.setflags(write=False)
        return cls(matrix)

    @property
    def R_ras_base(self) -> np.ndarray:
        return self.T_ras_base[:3, :3]

    @property
    def t_ras_mm(self) -> np.ndarray:
        return self.T_ras_base[:3, 3]

    def points_to_ras(self, points_base: np.ndarray) -> np.ndarray:
        """Points (K, 3) in m, base frame -> (K, 3) in mm, RAS."""
        return (np.asarray(points_base) * MM_PER_M) @ self.R_ras_base.T + self.t_ras_mm

    def points_to_base(self, points_ras_mm: np.ndarray) -> np.ndarray:
        """Points (K, 3) in mm, RAS -> (K, 3) in m, base frame."""
        return ((np.asarray(points_ras_mm) - self.t_ras_mm) @ self.R_ras_base) / MM_PER_M

    def directions_to_base(self, directions_ras: np.ndarray) -> np.ndarray:
        """Direction vectors (K, 3), RAS -> base frame (rotated only, not scaled)."""
        return np.asarray(directions_ras) @ self.R_ras_base

    def pose_to_ras(self, position_base: np.ndarray, R_base_tip: np.ndarray) -> np.ndarray:
        """A pose (m, base frame) -> the 4 x 4 TRANSFORM matrix (mm, RAS) of OpenIGTLink."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.R_ras_base @ R_base_tip
        matrix[:3, 3] = self.points_to_ras(np.asarray(position_base)[None])[0]
        return matrix

    def pose_to_base(self, matrix_ras: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A TRANSFORM matrix (mm, RAS) -> (position m, rotation R_base_x), ``ValueError``
        for a non-finite matrix or a rotation that is not rigid."""
        matrix = np.asarray(matrix_ras, dtype=float)
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            raise ValueError(f"transform is not a finite 4 x 4 matrix: {matrix.tolist()}")
        if not _rotation_is_rigid(matrix[:3, :3]):
            raise ValueError(f"transform's rotation is not rigid (scaled or sheared): {matrix[:3, :3].tolist()}")
        rotation = self.R_ras_base.T @ matrix[:3, :3]
        return self.points_to_base(matrix[:3, 3][None])[0], rotation


def polyline(points_base: np.ndarray, registration: Registration) -> tuple[np.ndarray, np.ndarray]:
    """A centreline (K, 3) in m, base frame -> POLYDATA's points (K, 3) mm RAS (float32)
    and its one line cell ``[K, 0, 1, ..., K-1]`` (uint32)."""
    points = registration.points_to_ras(points_base).astype(np.float32)
    lines = np.concatenate([[len(points)], np.arange(len(points))]).astype(np.uint32)
    return points, lines


def target_point(positions_ras_mm: Any, registration: Registration) -> np.ndarray:
    """The one point of a POINT message (mm, RAS) -> m, base frame; ``ValueError`` for
    none or several points, or a non-finite one."""
    points = np.asarray(positions_ras_mm, dtype=float).reshape(-1, 3)
    if len(points) != 1:
        raise ValueError(f"a Target POINT message must hold one point, not {len(points)}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"Target point is not finite: {points[0].tolist()}")
    return registration.points_to_base(points)[0]


def is_current_like(message_type: str, device_name: str) -> bool:
    """Whether a message looks like coil currents, which the bridge never accepts."""
    return message_type in _CURRENT_LIKE_TYPES or bool(_CURRENT_LIKE.search(device_name))


def slice_mapping(ijk_to_world_mm: np.ndarray, world: str, registration: Registration, frame_id: str) -> dict[str, Any]:
    """The slice of an IGTL IMAGE (its ``ijk_to_world`` matrix, mm, in ``world`` 'ras'
    or 'lps') as a Slice mapping in the base frame, SI (the ``mri/slice_plan`` format).

    Raises:
        ValueError: a non-finite matrix, an unknown world frame, a zero spacing or
            pixel axes that are not orthogonal.
    """
    matrix = np.asarray(ijk_to_world_mm, dtype=float)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"image matrix is not a finite 4 x 4 matrix: {matrix.tolist()}")
    if world not in ("ras", "lps"):
        raise ValueError(f"image world coordinate system {world!r} is neither 'ras' nor 'lps'")
    to_ras = np.eye(3) if world == "ras" else _RAS_OF_LPS
    steps_ras = to_ras @ matrix[:3, :3]  # columns: the i, j, k steps in mm, RAS
    spacings = np.linalg.norm(steps_ras, axis=0)
    if not np.all(spacings > 0.0):
        raise ValueError(f"image spacing must be > 0 mm along i, j and k, not {spacings.tolist()}")
    axes_ras = steps_ras / spacings
    if abs(float(axes_ras[:, 0] @ axes_ras[:, 1])) > _RIGID_TOLERANCE:
        raise ValueError("image rows and columns are not orthogonal")
    origin = registration.points_to_base((to_ras @ matrix[:3, 3])[None])[0]
    column_direction, row_direction = registration.directions_to_base(axes_ras[:, :2].T)
    return {
        "frame_id": frame_id,
        "origin": origin.tolist(),
        "row_direction": row_direction.tolist(),
        "column_direction": column_direction.tolist(),
        "pixel_spacing": [spacings[1] / MM_PER_M, spacings[0] / MM_PER_M],
        "thickness": spacings[2] / MM_PER_M,
    }


def slice_pixels(voxels: np.ndarray) -> np.ndarray:
    """The pixels (rows, columns) float32 of an IGTL IMAGE's voxels (k, j, i) of one
    slice and one component; ``ValueError`` otherwise."""
    image = np.asarray(voxels)
    if image.ndim != 3:
        raise ValueError(f"image has {image.ndim} axes (components?), expected one scalar slice (k, j, i)")
    if image.shape[0] != 1:
        raise ValueError(f"image holds {image.shape[0]} slices, expected one")
    if image.shape[1] < 1 or image.shape[2] < 1:
        raise ValueError(f"image is empty: {image.shape}")
    return np.ascontiguousarray(image[0], dtype=np.float32)
