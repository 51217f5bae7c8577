"""What the tracker holds of one slice's image during a fit (no ROS): the features found in
it, in metres in the plane, and the pixels about the voids whose pattern is fitted."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from magcath_ros.imaging.features import ImageFeatures
from magcath_ros.imaging.slices import Slice


@dataclass
class SliceData:
    """One image's features in its slice ``plane``, and what the fit matched to them."""

    plane: Slice
    found: ImageFeatures
    tube_uv: np.ndarray  # (n, 2) m in the plane (row, column axes)
    tube_weight: np.ndarray  # (n,)
    void_targets: dict  # set index -> (2,) m target of the set's middle, in the plane
    windows: list[Window] = field(default_factory=list)  # the voids whose pixels are fitted (void_pattern)
    tube_outside: np.ndarray | float = 1.0  # (n,): 1 for a tube pixel outside every window, else 0


@dataclass(frozen=True)
class Window:
    """The pixels of an image within ``radius`` of a void's predicted centre: coil set ``coil_set``,
    the box's slices ``rows`` and ``columns`` of the image, and the disc's mask over the box."""

    coil_set: int
    rows: slice
    columns: slice
    inside: np.ndarray

    @property
    def corner(self) -> tuple[int, int]:
        return (self.rows.start, self.columns.start)


def window(d: SliceData, coil_set: int, centre_uv: np.ndarray, radius: float) -> Window | None:
    """The window of ``radius`` (m) about ``centre_uv`` (m, in ``d``'s plane) in ``d``'s image, or
    ``None`` where less than 3 x 3 pixels of it lie in the image."""
    spacing = np.asarray(d.plane.pixel_spacing)
    full = d.found.deficit.shape
    centre = centre_uv / spacing
    r0 = max(0, int(centre[0] - radius / spacing[0]))
    r1 = min(full[0], int(centre[0] + radius / spacing[0]) + 2)
    c0 = max(0, int(centre[1] - radius / spacing[1]))
    c1 = min(full[1], int(centre[1] + radius / spacing[1]) + 2)
    if r1 - r0 < 3 or c1 - c0 < 3:
        return None
    rows, columns = np.mgrid[r0:r1, c0:c1]
    inside = ((rows - centre[0]) * spacing[0]) ** 2 + ((columns - centre[1]) * spacing[1]) ** 2 <= radius**2
    return Window(coil_set, slice(r0, r1), slice(c0, c1), inside)


def used_tube(d: SliceData, details: dict) -> tuple[np.ndarray, np.ndarray]:
    """The used tube pixels of ``d`` (per the residuals' ``details``): their distances (m) and their
    weights, zero for those inside a void's window (where the voids' pixels stand for them)."""
    used = details["tube_used"]
    return details["tube_distance"][used], (details["tube_weight"] * d.tube_outside)[used]


def project(plane: Slice, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane coordinates (K, 2) m along (rows, columns) from the origin, and offsets (K,) m."""
    rows, columns, offsets = plane.base_to_pixel(points)
    return np.column_stack([rows * plane.pixel_spacing[0], columns * plane.pixel_spacing[1]]), offsets
