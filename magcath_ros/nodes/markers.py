"""visualization_msgs/MarkerArray messages for RViz and Foxglove: the catheter, the target, the measurement.

Three builders, one per topic (frame = the base frame, lifetime 0, SI units: m, T, A):

* :class:`CatheterMarkers` -> ``catheter/markers`` (model node): the tube, each coil set,
  the side-coil moments, the field and the tip frame of a :class:`~magcath_ros.model.Solution`.
* :class:`TargetMarkers` -> ``catheter/target_markers`` (inverse node): the target and the
  tip the command reaches, coloured by the inverse's status.
* :func:`measured_markers` -> ``catheter/measured_markers`` (scanner simulator): the
  measured tip and, optionally, the measured centreline.

Every element has a fixed ``ns``/``id``, so an update replaces what a viewer shows and
never accumulates; an element that has nothing to show (a coil without current, no
field, no reached tip) is sent with ``action = DELETE`` under its id. :func:`delete_all`
is the DELETEALL (empty ``ns``: every marker of the topic, in RViz and in Foxglove) a
node sends when it starts.

The tube is a chain of CYLINDER markers, one per segment between consecutive end points
of the centreline, with a SPHERE_LIST of the same diameter on the end points to close the
joints (its points are the Path's positions). Both RViz and Foxglove draw CYLINDERs as
lit solids, ``scale.x``/``scale.y`` the diameter and ``scale.z`` the height along the
marker's z axis, in metres. A LINE_STRIP's ``scale.x`` is a width in metres in both
too, but both draw it as a flat, unlit, camera-facing ribbon (RViz's BillboardLine,
Foxglove's Line2 in world units): no depth cue and no sense of the tube's round section.

:class:`CatheterMarkers` and :class:`TargetMarkers` own one preallocated MarkerArray each
and refill it in place (see :class:`magcath_ros.nodes.conversions.PathBuffer` for why
publishing it and refilling it afterwards is safe). Only drawing geometry is computed
here (points along the centreline polyline, the orientation of a cylinder between two
points); the shape, frames and coil moments come from the model's Solution and Catheter.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from magcath_ros.model import Catheter, Solution

#: Drawn length (m) of a coil set the catheter YAML gives as a point (``length`` 0).
DEFAULT_COIL_SET_LENGTH = 0.005
#: Diameter of a coil set's cylinder relative to the tube's outer diameter (the windings sit on the tube).
COIL_SET_DIAMETER_RATIO = 1.4
#: Length (m) of a side coil's moment arrow at its largest current.
SIDE_COIL_ARROW_LENGTH = 0.010
#: Length (m) of the field arrow per tesla.
FIELD_ARROW_M_PER_T = 0.010
#: Length (m) of each axis of the tip frame.
TIP_AXIS_LENGTH = 0.008
#: Height (m) of the text markers' capital letters.
TEXT_HEIGHT = 0.004
#: Diameters (m) of the target and reached-tip spheres, the measured tip and the measured line.
TARGET_DIAMETER = 0.004
REACHED_DIAMETER = 0.0025
MEASURED_TIP_DIAMETER = 0.003
MEASURED_LINE_WIDTH = 0.0008

NS_TUBE = "tube"
NS_TUBE_JOINTS = "tube_joints"
NS_COIL_SETS = "coil_sets"
NS_SIDE_COILS = "side_coils"
NS_FIELD = "field"
NS_TIP_FRAME = "tip_frame"
NS_STATUS = "status"
NS_TARGET = "target"
NS_MEASURED = "measured"

_AXIAL_TOLERANCE = 1e-6  # a coil whose local axis is within this of +-z is an axial coil


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


TUBE_COLOUR = _rgba(0.92, 0.84, 0.62)
STALE_COLOUR = _rgba(0.55, 0.55, 0.55, 0.6)
SIDE_COIL_COLOUR = _rgba(1.0, 0.6, 0.0)
FIELD_COLOUR = _rgba(0.7, 0.3, 1.0)
TEXT_COLOUR = _rgba(1.0, 0.9, 0.4)
WARNING_COLOUR = _rgba(1.0, 0.3, 0.2)
AXIS_COLOURS = (_rgba(0.9, 0.1, 0.1), _rgba(0.1, 0.8, 0.1), _rgba(0.1, 0.3, 1.0))  # x, y, z
MEASURED_COLOUR = _rgba(0.0, 0.85, 0.95)
#: The inverse's statuses: reached (green), closest (orange, out of reach), failed (red).
STATUS_COLOURS = {"reached": _rgba(0.1, 0.8, 0.2), "closest": _rgba(1.0, 0.55, 0.0), "failed": _rgba(0.9, 0.1, 0.1)}


_TEXT_OFFSET = np.array([0.0, 0.0, -TARGET_DIAMETER - TEXT_HEIGHT])  # above the target (the clamp side)
_TRANSLUCENT_STATUS_COLOURS = {k: _rgba(c.r, c.g, c.b, 0.45) for k, c in STATUS_COLOURS.items()}


def axial_current_colour(fraction: float) -> tuple[float, float, float]:
    """A coil set's colour for a signed axial current fraction I / I_max in [-1, 1]:
    white at 0, towards red for positive currents and blue for negative ones."""
    f = min(abs(fraction), 1.0)
    fade = 1.0 - 0.85 * f
    return (1.0, fade, fade) if fraction >= 0.0 else (fade, fade, 1.0)


# --------------------------------------------------------------------------- drawing geometry


def cylinder_quaternions(axes: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) turning the z axis onto each unit vector of ``axes`` (K, 3)
    by the shortest arc (a cylinder marker's axis is its z axis)."""
    axes = np.asarray(axes, dtype=float).reshape(-1, 3)
    q = np.stack([-axes[:, 1], axes[:, 0], np.zeros(len(axes)), 1.0 + axes[:, 2]], axis=1)
    norm = np.linalg.norm(q, axis=1)
    flipped = norm < 1e-9  # axis along -z: half a turn about x
    q[flipped] = (1.0, 0.0, 0.0, 0.0)
    norm[flipped] = 1.0
    return q / norm[:, None]


def _unit(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit vectors, lengths) of the rows of ``vectors``; a zero row gives +z."""
    lengths = np.linalg.norm(vectors, axis=-1)
    safe = np.where(lengths > 0.0, lengths, 1.0)
    units = vectors / safe[..., None]
    units[lengths == 0.0] = (0.0, 0.0, 1.0)
    return units, lengths


@dataclass(frozen=True)
class _PolylinePoints:
    """Where points at fixed arc lengths sit on the centreline polyline (node k to k+1, weight w)."""

    index: np.ndarray  # (M,) int
    weight: np.ndarray  # (M,) in [0, 1]

    @staticmethod
    def at(arc_lengths: np.ndarray, s: np.ndarray) -> _PolylinePoints:
        k = np.clip(np.searchsorted(arc_lengths, s, side="right") - 1, 0, len(arc_lengths) - 2)
        w = (s - arc_lengths[k]) / (arc_lengths[k + 1] - arc_lengths[k])
        return _PolylinePoints(k, np.clip(w, 0.0, 1.0))

    def of(self, positions: np.ndarray) -> np.ndarray:
        a, b = positions[self.index], positions[self.index + 1]
        return a + self.weight[:, None] * (b - a)


# --------------------------------------------------------------------------- message helpers


def _marker(header: Header, ns: str, marker_id: int, kind: int, colour: ColorRGBA, points: int = 0) -> Marker:
    marker = Marker(ns=ns, id=marker_id, type=kind, action=Marker.ADD)
    marker.header = header  # shared: one stamp and frame for the whole array
    marker.color = colour
    marker.pose.orientation.w = 1.0
    marker.points = [Point() for _ in range(points)]
    return marker


def _arrow(header: Header, ns: str, marker_id: int, colour: ColorRGBA, shaft: float) -> Marker:
    """An ARROW from ``points[0]`` to ``points[1]``: shaft and head diameters in scale.x, y."""
    marker = _marker(header, ns, marker_id, Marker.ARROW, colour, points=2)
    marker.scale.x, marker.scale.y = shaft, 2.0 * shaft
    return marker


def _text(header: Header, ns: str, marker_id: int, colour: ColorRGBA, position: Sequence[float]) -> Marker:
    marker = _marker(header, ns, marker_id, Marker.TEXT_VIEW_FACING, colour)
    marker.scale.z = TEXT_HEIGHT
    marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (float(v) for v in position)
    return marker


def _set_arrow(marker: Marker, start: Sequence[float], end: Sequence[float], length: float) -> None:
    """Point the arrow from ``start`` to ``end`` (``length`` m apart), or DELETE it when that is 0."""
    if length <= 0.0:
        marker.action = Marker.DELETE
        return
    marker.action = Marker.ADD
    a, b = marker.points
    a.x, a.y, a.z = start
    b.x, b.y, b.z = end
    marker.scale.z = float(min(0.3 * length, 3.0 * marker.scale.y))  # head length


def _set_position(marker: Marker, position: Sequence[float]) -> None:
    p = marker.pose.position
    p.x, p.y, p.z = position


def delete_all(frame_id: str, stamp: Time) -> MarkerArray:
    """One DELETEALL marker (empty ``ns``): a viewer drops every marker of the topic."""
    marker = Marker(ns="", id=0, type=Marker.ARROW, action=Marker.DELETEALL)
    marker.header.frame_id = frame_id
    marker.header.stamp = stamp
    return MarkerArray(markers=[marker])


# --------------------------------------------------------------------------- the catheter


class CatheterMarkers:
    """The markers of one catheter on one discretisation, refilled for each solution.

    Elements (``ns``: ids):

    * ``tube``: 0..N-1, a CYLINDER per segment at the tube's outer diameter, from end
      point k to k+1 of the centreline; ``tube_joints``: 0, a SPHERE_LIST of the end
      points (clamp to tip, the Path's positions), same diameter.
    * ``coil_sets``: one CYLINDER per coil set (catheter YAML order) over its section
      ``[position - length, position]`` of arc length, along the chord of the
      centreline there, ``COIL_SET_DIAMETER_RATIO`` times the tube's diameter; a set
      given as a point (``length`` 0) is drawn ``DEFAULT_COIL_SET_LENGTH`` long towards
      the clamp. Colour: :func:`axial_current_colour` of the set's axial moment over its
      largest (for one axial coil, I / I_max).
    * ``side_coils``: one ARROW per coil not along the local axis (catheter order of
      those coils) from the set's centre along its moment ``R_base_node axis sign(I)``,
      ``SIDE_COIL_ARROW_LENGTH * |I| / I_max`` long; DELETE at 0 A.
    * ``field``: 0 an ARROW from the base origin along B, ``FIELD_ARROW_M_PER_T`` m per T
      (DELETE at 0 T); 1 a TEXT with B in tesla.
    * ``tip_frame``: 0, 1, 2 ARROWs along the tip frame's x, y, z (red, green, blue).
    * ``status``: 0 a TEXT at the base saying STALE (the last solve failed; every other
      marker grey: the last good shape is shown) or that the equilibrium is unstable;
      DELETE otherwise.
    """

    def __init__(self, catheter: Catheter, arc_lengths: np.ndarray, frame_id: str) -> None:
        self._arc_lengths = np.asarray(arc_lengths, dtype=float)
        segments = len(self._arc_lengths) - 1
        diameter = catheter.tube.outer_diameter
        self._header = Header(frame_id=frame_id)
        header = self._header

        self._tube = [_marker(header, NS_TUBE, k, Marker.CYLINDER, TUBE_COLOUR) for k in range(segments)]
        for marker in self._tube:
            marker.scale.x = marker.scale.y = diameter
        self._joints = _marker(header, NS_TUBE_JOINTS, 0, Marker.SPHERE_LIST, TUBE_COLOUR, points=segments + 1)
        self._joints.scale.x = self._joints.scale.y = self._joints.scale.z = diameter

        self._init_coils(catheter, header)

        self._field_arrow = _arrow(header, NS_FIELD, 0, FIELD_COLOUR, 0.5 * diameter)
        self._field_text = _text(header, NS_FIELD, 1, TEXT_COLOUR, (0.0, 0.0, -2.0 * TEXT_HEIGHT))
        self._tip_axes = [_arrow(header, NS_TIP_FRAME, i, AXIS_COLOURS[i], 0.2 * diameter) for i in range(3)]
        self._status = _text(header, NS_STATUS, 0, WARNING_COLOUR, (0.0, 0.0, -4.0 * TEXT_HEIGHT))

        self.msg = MarkerArray(
            markers=[
                *self._tube, self._joints, *self._sets, *self._side_arrows,
                self._field_arrow, self._field_text, *self._tip_axes, self._status,
            ]
        )  # fmt: skip
        self._normal_colours = [(m, m.color) for m in self.msg.markers if m is not self._status]

    def _init_coils(self, catheter: Catheter, header: Header) -> None:
        coils = catheter.coils
        sets = catheter.coil_sets
        self._max_currents = np.array([c.max_current for c in coils])
        # Signed axial moment per ampere of each coil (A m^2 / A) in its set's row.
        self._axial = np.zeros((len(sets), len(coils)))
        side: list[tuple[int, int, np.ndarray]] = []  # (coil index, set index, unit local axis)
        column = 0
        start, end = [], []
        for i, coil_set in enumerate(sets):
            for coil in coil_set.coils:
                axis = np.asarray(coil.axis, dtype=float)
                if np.linalg.norm(axis[:2]) <= _AXIAL_TOLERANCE:
                    self._axial[i, column] = coil.moment_per_ampere[2]
                else:
                    side.append((column, i, axis / np.linalg.norm(axis)))
                column += 1
            length = coil_set.length if coil_set.length > 0.0 else DEFAULT_COIL_SET_LENGTH
            s1 = coil_set.position
            s0 = s1 - length
            if s0 < 0.0:  # only a default length reaches past the clamp: draw it from the clamp
                s0, s1 = 0.0, length
            start.append(s0)
            end.append(s1)
        self._axial_max = np.abs(self._axial) @ self._max_currents
        self._set_ends = (_PolylinePoints.at(self._arc_lengths, np.array(start)),
                          _PolylinePoints.at(self._arc_lengths, np.array(end)))  # fmt: skip
        self._set_lengths = np.array(end) - np.array(start)
        self._set_nodes = np.array(
            [int(np.argmin(np.abs(self._arc_lengths - s.position))) for s in sets], dtype=int
        )  # the node whose frame holds the set's moments (the model puts every set on a node)
        diameter = COIL_SET_DIAMETER_RATIO * catheter.tube.outer_diameter
        self._set_colours = [ColorRGBA(a=1.0) for _ in sets]  # refilled from the currents
        self._sets = [_marker(header, NS_COIL_SETS, i, Marker.CYLINDER, c) for i, c in enumerate(self._set_colours)]
        for marker, length in zip(self._sets, self._set_lengths.tolist(), strict=True):
            marker.scale.x = marker.scale.y = diameter
            marker.scale.z = length
        self._side = side
        self._side_arrows = [
            _arrow(header, NS_SIDE_COILS, j, SIDE_COIL_COLOUR, 0.15 * catheter.tube.outer_diameter)
            for j in range(len(side))
        ]

    @property
    def frame_id(self) -> str:
        return self._header.frame_id

    def fill(self, solution: Solution, stamp: Time, stale: str = "") -> MarkerArray:
        """The markers of ``solution`` (its shape, currents and field), stamped ``stamp``.

        ``stale``: why the shown shape is not the current state (a failed solve); every
        marker turns grey and the status text says STALE with that reason.
        """
        self._header.stamp = stamp
        positions = np.asarray(solution.positions, dtype=float)
        self._fill_tube(positions)
        centres = self._fill_coil_sets(positions, np.asarray(solution.currents, dtype=float))
        self._fill_side_coils(centres, solution)
        self._fill_field(np.asarray(solution.field, dtype=float))
        tip, frame = positions[-1], np.asarray(solution.rotations[-1], dtype=float)
        for i, marker in enumerate(self._tip_axes):
            _set_arrow(marker, tip.tolist(), (tip + TIP_AXIS_LENGTH * frame[:, i]).tolist(), TIP_AXIS_LENGTH)
        self._fill_status(solution, stale)
        return self.msg

    def _fill_tube(self, positions: np.ndarray) -> None:
        axes, lengths = _unit(np.diff(positions, axis=0))
        centres = 0.5 * (positions[1:] + positions[:-1])
        quaternions = cylinder_quaternions(axes)
        rows = zip(self._tube, centres.tolist(), quaternions.tolist(), lengths.tolist(), strict=True)
        for marker, c, q, length in rows:
            pose = marker.pose
            p, o = pose.position, pose.orientation
            p.x, p.y, p.z = c
            o.x, o.y, o.z, o.w = q
            marker.scale.z = length
        for point, p in zip(self._joints.points, positions.tolist(), strict=True):
            point.x, point.y, point.z = p

    def _fill_coil_sets(self, positions: np.ndarray, currents: np.ndarray) -> np.ndarray:
        a, b = self._set_ends[0].of(positions), self._set_ends[1].of(positions)
        axes, _ = _unit(b - a)
        centres = 0.5 * (a + b)
        quaternions = cylinder_quaternions(axes)
        with np.errstate(invalid="ignore", divide="ignore"):
            fractions = np.where(self._axial_max > 0.0, (self._axial @ currents) / self._axial_max, 0.0)
        rows = zip(self._sets, self._set_colours, centres.tolist(), quaternions.tolist(), fractions.tolist(),
                   strict=True)  # fmt: skip
        for marker, colour, c, q, fraction in rows:
            pose = marker.pose
            p, o = pose.position, pose.orientation
            p.x, p.y, p.z = c
            o.x, o.y, o.z, o.w = q
            colour.r, colour.g, colour.b = axial_current_colour(fraction)
        return centres

    def _fill_side_coils(self, centres: np.ndarray, solution: Solution) -> None:
        for marker, (column, set_index, axis) in zip(self._side_arrows, self._side, strict=True):
            current = float(solution.currents[column])
            fraction = min(abs(current) / self._max_currents[column], 1.0)
            direction = np.sign(current) * (solution.rotations[self._set_nodes[set_index]] @ axis)
            start = centres[set_index]
            length = SIDE_COIL_ARROW_LENGTH * fraction
            _set_arrow(marker, start.tolist(), (start + length * direction).tolist(), length)

    def _fill_field(self, field: np.ndarray) -> None:
        magnitude = float(np.linalg.norm(field))
        end = FIELD_ARROW_M_PER_T * field
        _set_arrow(self._field_arrow, (0.0, 0.0, 0.0), end.tolist(), FIELD_ARROW_M_PER_T * magnitude)
        bx, by, bz = field.tolist()
        self._field_text.text = f"B = {magnitude:.3f} T ({bx:+.3f}, {by:+.3f}, {bz:+.3f}) T"

    def _fill_status(self, solution: Solution, stale: str) -> None:
        for marker, colour in self._normal_colours:
            marker.color = STALE_COLOUR if stale else colour
        if stale:
            self._status.action = Marker.ADD
            self._status.text = f"STALE: {stale[:120]}; showing the last good shape"
        elif not solution.stable:
            self._status.action = Marker.ADD
            self._status.text = f"UNSTABLE equilibrium: {solution.message[:120]}"
        else:
            self._status.action = Marker.DELETE


# --------------------------------------------------------------------------- the inverse's target


class TargetMarkers:
    """The inverse's target and reached tip (``ns`` ``target``), refilled for each solve.

    Ids: 0 the target, a translucent SPHERE ``TARGET_DIAMETER`` across; 1 the tip the
    command reaches, an opaque SPHERE ``REACHED_DIAMETER`` across (DELETE when there is
    none); 2 a TEXT above the target with the status. Both spheres take the status
    colour of :data:`STATUS_COLOURS` (reached, closest, failed).
    """

    def __init__(self, frame_id: str) -> None:
        self._header = Header(frame_id=frame_id)
        self._target = _marker(self._header, NS_TARGET, 0, Marker.SPHERE, ColorRGBA())
        self._target.scale.x = self._target.scale.y = self._target.scale.z = TARGET_DIAMETER
        self._reached = _marker(self._header, NS_TARGET, 1, Marker.SPHERE, ColorRGBA())
        self._reached.scale.x = self._reached.scale.y = self._reached.scale.z = REACHED_DIAMETER
        self._text = _text(self._header, NS_TARGET, 2, TEXT_COLOUR, (0.0, 0.0, 0.0))
        self.msg = MarkerArray(markers=[self._target, self._reached, self._text])

    def fill(
        self, target: np.ndarray, reached: np.ndarray | None, status: str, stamp: Time, text: str = ""
    ) -> MarkerArray:
        """Markers of a target (m, base frame), the tip reached (``None``: none) and the status.

        Raises:
            ValueError: ``status`` is not one of reached, closest, failed.
        """
        if status not in STATUS_COLOURS:
            raise ValueError(f"status must be one of {sorted(STATUS_COLOURS)}, not {status!r}")
        self._header.stamp = stamp
        colour = STATUS_COLOURS[status]
        target = np.asarray(target, dtype=float)
        _set_position(self._target, target.tolist())
        self._target.color = _TRANSLUCENT_STATUS_COLOURS[status]
        if reached is None:
            self._reached.action = Marker.DELETE
        else:
            self._reached.action = Marker.ADD
            _set_position(self._reached, np.asarray(reached, dtype=float).tolist())
            self._reached.color = colour
        _set_position(self._text, (target + _TEXT_OFFSET).tolist())
        self._text.text = f"{status}: {text}" if text else status
        return self.msg


# --------------------------------------------------------------------------- the measurement


def measured_markers(tip: np.ndarray, path: np.ndarray | None, frame_id: str, stamp: Time) -> MarkerArray:
    """The measured tip (m, ``(3,)``) and measured centreline (m, ``(K, 3)``, K >= 2, or
    ``None``) as markers (``ns`` ``measured``): id 0 a SPHERE ``MEASURED_TIP_DIAMETER``
    across, id 1 a LINE_STRIP ``MEASURED_LINE_WIDTH`` wide (DELETE without a path), cyan.

    Raises:
        ValueError: a non-finite or wrongly shaped tip or path.
    """
    tip = np.asarray(tip, dtype=float)
    if tip.shape != (3,) or not np.all(np.isfinite(tip)):
        raise ValueError(f"measured tip must be 3 finite coordinates (m), got {tip.tolist()}")
    header = Header(frame_id=frame_id, stamp=stamp)
    sphere = _marker(header, NS_MEASURED, 0, Marker.SPHERE, MEASURED_COLOUR)
    sphere.scale.x = sphere.scale.y = sphere.scale.z = MEASURED_TIP_DIAMETER
    _set_position(sphere, tip.tolist())
    line = _marker(header, NS_MEASURED, 1, Marker.LINE_STRIP, MEASURED_COLOUR)
    line.scale.x = MEASURED_LINE_WIDTH
    if path is None:
        line.action = Marker.DELETE
    else:
        points = np.asarray(path, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2 or not np.all(np.isfinite(points)):
            raise ValueError(f"measured path must be K >= 2 finite points (K, 3) in m, got shape {points.shape}")
        line.points = [Point(x=x, y=y, z=z) for x, y, z in points.tolist()]
    return MarkerArray(markers=[sphere, line])
