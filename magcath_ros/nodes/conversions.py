"""Between ROS messages and the model's numpy types; input checks that name
what was wrong. No physics here: that is :mod:`magcath_ros.model`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import JointState, MagneticField

from magcath_ros.model.so3 import quaternion_from_rotation, rotation_from_quaternion


def stamp_ns(stamp: Time) -> int:
    """A message stamp in integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def pose_stamped(position: np.ndarray, rotation: np.ndarray, frame_id: str, stamp: Time) -> PoseStamped:
    """A PoseStamped of a position (3,) m and a rotation (3, 3)."""
    return pose_stamped_of(position, quaternion_from_rotation(rotation[None])[0], frame_id, stamp)


def pose_stamped_of(position: np.ndarray, quaternion: np.ndarray, frame_id: str, stamp: Time) -> PoseStamped:
    """A PoseStamped of a position (3,) m and a quaternion (x, y, z, w) already converted."""
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    position_msg, orientation = msg.pose.position, msg.pose.orientation
    position_msg.x, position_msg.y, position_msg.z = position.tolist()
    orientation.x, orientation.y, orientation.z, orientation.w = quaternion.tolist()
    return msg


def path(positions: np.ndarray, rotations: np.ndarray, frame_id: str, stamp: Time) -> Path:
    """A new nav_msgs/Path of the segment end points, clamp to tip."""
    return PathBuffer(frame_id, len(positions)).fill(positions, quaternion_from_rotation(rotations), stamp)


class PathBuffer:
    """One nav_msgs/Path of ``count`` poses, refilled in place for every shape.

    Building a Path allocates a PoseStamped (with its Header, Pose, Point and
    Quaternion) per pose; refilling one message sets only the numbers. Reuse is
    safe: ``Publisher.publish`` converts and serialises the message before it
    returns (the middleware keeps its own copy), so the next :meth:`fill` cannot
    change what was sent. Every pose shares the Path's header object.
    """

    def __init__(self, frame_id: str, count: int) -> None:
        self.msg = Path()
        self.msg.header.frame_id = frame_id
        self.msg.poses = [PoseStamped(header=self.msg.header) for _ in range(count)]
        self._fields = [(item.pose.position, item.pose.orientation) for item in self.msg.poses]

    def fill(self, positions: np.ndarray, quaternions: np.ndarray, stamp: Time) -> Path:
        """The Path of positions (count, 3) m and quaternions (count, 4) (x, y, z, w), stamped ``stamp``."""
        if len(positions) != len(self._fields) or len(quaternions) != len(self._fields):
            raise ValueError(f"{len(positions)} positions and {len(quaternions)} quaternions for a Path of "
                             f"{len(self._fields)} poses")  # fmt: skip
        self.msg.header.stamp = stamp
        for (position, orientation), p, q in zip(self._fields, positions.tolist(), quaternions.tolist(), strict=True):
            position.x, position.y, position.z = p
            orientation.x, orientation.y, orientation.z, orientation.w = q
        return self.msg


def pose_arrays(msg: Path | PoseStamped) -> tuple[np.ndarray, np.ndarray]:
    """(positions (K, 3), rotations (K, 3, 3)) of a Path or a PoseStamped."""
    items = [msg.pose] if isinstance(msg, PoseStamped) else [p.pose for p in msg.poses]
    positions = np.array([[p.position.x, p.position.y, p.position.z] for p in items]).reshape(-1, 3)
    quaternions = np.array([[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] for p in items])
    return positions, rotation_from_quaternion(quaternions.reshape(-1, 4))


def currents_update(msg: JointState, coil_names: Sequence[str]) -> dict[str, float]:
    """The currents (A) a JointState names, as {coil: ampere}; ``ValueError``
    saying what is wrong for mismatched lengths, unknown or repeated names, or
    non-finite values. Range limits are the model's to check."""
    names, efforts = list(msg.name), list(msg.effort)
    if len(names) != len(efforts):
        raise ValueError(f"JointState has {len(names)} names but {len(efforts)} efforts (currents in A)")
    if not names:
        raise ValueError("JointState names no coil")
    known = set(coil_names)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown coil name(s) {unknown}; coils are {list(coil_names)}")
    if len(set(names)) != len(names):
        raise ValueError(f"coil names repeat in {names}")
    out = {}
    for name, value in zip(names, efforts, strict=True):
        if not np.isfinite(value):
            raise ValueError(f"current of coil {name!r} is {value}")
        out[name] = float(value)
    return out


def field_vector(msg: MagneticField, base_frame: str) -> np.ndarray:
    """The field (T) of a MagneticField in the base frame, or ``ValueError``."""
    if msg.header.frame_id != base_frame:
        raise ValueError(f"magnetic field in frame {msg.header.frame_id!r}, expected the base frame {base_frame!r}")
    b = np.array([msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z])
    if not np.all(np.isfinite(b)):
        raise ValueError(f"magnetic field is not finite: {b.tolist()}")
    return b


def time_msg(nanoseconds: int) -> Time:
    """A ``builtin_interfaces/Time`` of integer nanoseconds."""
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def diagnostics(
    level: bytes, name: str, message: str, frame_id: str, values: dict[str, str], stamp: Time
) -> DiagnosticArray:
    """A DiagnosticArray holding one status (``hardware_id`` = the frame)."""
    status = DiagnosticStatus(
        level=level,
        name=name,
        message=message,
        hardware_id=frame_id,
        values=[KeyValue(key=k, value=v) for k, v in values.items()],
    )
    array = DiagnosticArray(status=[status])
    array.header.stamp = stamp
    array.header.frame_id = frame_id
    return array
