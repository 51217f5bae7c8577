"""An MR slice's geometry: where its pixels are in the base frame.

A :class:`Slice` is a plane of pixels in the base frame (the clamp; SI units, m):
``origin`` is the centre of pixel (row 0, column 0); ``row_direction`` and
``column_direction`` are unit vectors along increasing row and column index;
``pixel_spacing`` is (between rows, between columns); ``thickness`` is the slab's extent
along the normal ``row_direction x column_direction``, centred on the plane. The slice
plan on the wire is a list of :meth:`Slice.to_mapping` (the JSON of ``mri/slice_plan``);
:func:`slice_from_mapping` reads one back, naming the bad field.

The default :data:`CORONAL` slice is the paper's: the base frame's x-z plane through the
clamp (y = 0), 2.19 mm pixels, 128 x 128 (:data:`DEFAULT_SHAPE`), 5 mm thick, rows
along +z (down the hanging catheter), columns along +x, centred on the catheter's
reach (x = 0, z = 80 mm). The optional :data:`SAGITTAL` slice is the y-z plane through
the clamp, rows along +z and columns along +y. ASSUMPTION: the paper gives the pixel
(2.19 mm) and the orientation; the matrix and the thickness are typical values, not
stated there.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_PIXEL = 2.19e-3  # m, the paper's in-plane pixel (Section IV-C)
DEFAULT_SHAPE = (128, 128)  # rows, columns; ASSUMPTION
DEFAULT_THICKNESS = 5e-3  # m; ASSUMPTION
DEFAULT_CENTRE = (0.0, 0.0, 0.08)  # m, base frame: the middle of the catheter's reach

_KEYS = ("frame_id", "origin", "row_direction", "column_direction", "pixel_spacing", "thickness")
_UNIT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Slice:
    """One slice (m, base frame); see the module docstring. Validated on construction
    (``ValueError`` naming the bad field)."""

    frame_id: str
    origin: tuple[float, float, float]  # m, centre of pixel (0, 0)
    row_direction: tuple[float, float, float]  # unit, along increasing row index
    column_direction: tuple[float, float, float]  # unit, along increasing column index
    pixel_spacing: tuple[float, float]  # m, (row, column)
    thickness: float  # m, along the normal

    def __post_init__(self) -> None:
        where = f"slice {self.frame_id!r}"
        if not isinstance(self.frame_id, str) or not self.frame_id.strip():
            raise ValueError(f"slice: frame_id must be a non-empty string, got {self.frame_id!r}")
        object.__setattr__(self, "origin", _vector(self.origin, 3, f"{where}: origin"))
        for name in ("row_direction", "column_direction"):
            v = _vector(getattr(self, name), 3, f"{where}: {name}")
            norm = math.sqrt(sum(c * c for c in v))
            if abs(norm - 1.0) > _UNIT_TOLERANCE:
                raise ValueError(f"{where}: {name} must be a unit vector, got {list(v)} (norm {norm:.9g})")
            object.__setattr__(self, name, v)
        dot = float(np.dot(self.row_direction, self.column_direction))
        if abs(dot) > _UNIT_TOLERANCE:
            raise ValueError(f"{where}: column_direction must be orthogonal to row_direction (dot product {dot:.3g})")
        spacing = _vector(self.pixel_spacing, 2, f"{where}: pixel_spacing")
        if min(spacing) <= 0.0:
            raise ValueError(f"{where}: pixel_spacing must be > 0 m, got {list(spacing)}")
        object.__setattr__(self, "pixel_spacing", spacing)
        thickness = _number(self.thickness, f"{where}: thickness")
        if thickness <= 0.0:
            raise ValueError(f"{where}: thickness must be > 0 m, got {thickness!r}")
        object.__setattr__(self, "thickness", thickness)

    @functools.cached_property
    def axes(self) -> np.ndarray:
        """(3, 3): rows are ``row_direction``, ``column_direction`` and :attr:`normal`."""
        rows, columns = np.asarray(self.row_direction), np.asarray(self.column_direction)
        axes = np.array([rows, columns, np.cross(rows, columns)])
        axes.setflags(write=False)
        return axes

    @property
    def normal(self) -> np.ndarray:
        """The unit normal ``row_direction x column_direction`` (base frame)."""
        return self.axes[2]

    def pixel_to_base(self, rows: Any, columns: Any) -> np.ndarray:
        """Base-frame points (..., 3) m of (fractional) pixel indices ``rows``, ``columns``."""
        r = np.asarray(rows, dtype=float)[..., None]
        c = np.asarray(columns, dtype=float)[..., None]
        dr, dc = self.pixel_spacing
        return (
            np.asarray(self.origin)
            + r * dr * np.asarray(self.row_direction)
            + c * dc * np.asarray(self.column_direction)
        )

    def base_to_pixel(self, points_base: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fractional (rows, columns) of base-frame points (..., 3) m and their signed
        distance (m) from the plane along :attr:`normal`."""
        d = (np.asarray(points_base, dtype=float) - np.asarray(self.origin)) @ self.axes.T
        return d[..., 0] / self.pixel_spacing[0], d[..., 1] / self.pixel_spacing[1], d[..., 2]

    def to_mapping(self) -> dict[str, Any]:
        """The JSON-ready mapping of the slice plan (lists of floats, m)."""
        return {
            "frame_id": self.frame_id,
            "origin": list(self.origin),
            "row_direction": list(self.row_direction),
            "column_direction": list(self.column_direction),
            "pixel_spacing": list(self.pixel_spacing),
            "thickness": self.thickness,
        }


def centred_slice(
    frame_id: str,
    row_direction: Iterable[float],
    column_direction: Iterable[float],
    centre: Iterable[float] = DEFAULT_CENTRE,
    shape: tuple[int, int] = DEFAULT_SHAPE,
    pixel: float | tuple[float, float] = DEFAULT_PIXEL,
    thickness: float = DEFAULT_THICKNESS,
) -> Slice:
    """A slice of ``shape`` pixels whose field of view is centred on ``centre`` (m, base frame)."""
    spacing = (float(pixel), float(pixel)) if np.isscalar(pixel) else tuple(float(p) for p in pixel)  # type: ignore[union-attr]
    rows = np.asarray(tuple(row_direction), dtype=float)
    columns = np.asarray(tuple(column_direction), dtype=float)
    origin = (
        np.asarray(tuple(centre), dtype=float)
        - (shape[0] - 1) / 2.0 * spacing[0] * rows
        - (shape[1] - 1) / 2.0 * spacing[1] * columns
    )
    return Slice(frame_id, tuple(origin), tuple(rows), tuple(columns), spacing, thickness)  # type: ignore[arg-type]


def slice_from_mapping(mapping: Any, where: str = "slice") -> Slice:
    """A :class:`Slice` from its mapping (the keys of :meth:`Slice.to_mapping`);
    ``ValueError`` naming ``where`` and the missing, unknown or bad field."""
    if not isinstance(mapping, Mapping):
        raise ValueError(f"{where}: expected a mapping with keys {list(_KEYS)}, got {type(mapping).__name__}")
    missing = [k for k in _KEYS if k not in mapping]
    if missing:
        raise ValueError(f"{where}: missing field(s) {missing}")
    unknown = sorted(set(mapping) - set(_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; the fields are {list(_KEYS)}")
    frame_id = mapping["frame_id"]
    if not isinstance(frame_id, str) or not frame_id.strip():
        raise ValueError(f"{where}: frame_id must be a non-empty string, got {frame_id!r}")
    try:
        return Slice(
            frame_id=frame_id,
            origin=mapping["origin"],
            row_direction=mapping["row_direction"],
            column_direction=mapping["column_direction"],
            pixel_spacing=mapping["pixel_spacing"],
            thickness=mapping["thickness"],
        )
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from None


def slices_from_mappings(items: Any, where: str = "slices") -> tuple[Slice, ...]:
    """Slices from a list of mappings (``where[i]`` named in an error); frame_ids must be unique."""
    if isinstance(items, (str, bytes, Mapping)) or not isinstance(items, Iterable):
        raise ValueError(f"{where}: expected a list of slice mappings, got {type(items).__name__}")
    out = tuple(slice_from_mapping(item, f"{where}[{i}]") for i, item in enumerate(items))
    seen: set[str] = set()
    for i, s in enumerate(out):
        if s.frame_id in seen:
            raise ValueError(f"{where}[{i}]: frame_id {s.frame_id!r} is used by an earlier slice")
        seen.add(s.frame_id)
    return out


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{what} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return x


def _vector(value: Any, size: int, what: str) -> tuple[float, ...]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
        raise ValueError(f"{what} must be {size} numbers, got {value!r}")
    items = list(value)
    if len(items) != size:
        raise ValueError(f"{what} must have {size} components, got {len(items)}")
    return tuple(_number(v, what) for v in items)


#: The paper's slice: base x-z through the clamp, rows along +z, columns along +x.
CORONAL = centred_slice("coronal", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0))
#: The optional second slice: base y-z through the clamp, rows along +z, columns along +y.
SAGITTAL = centred_slice("sagittal", (0.0, 0.0, 1.0), (0.0, 1.0, 0.0))
