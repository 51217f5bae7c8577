"""Between ROS messages and the model's numpy types; input checks that name
what was wrong. No physics here: that is :mod:`magcath_ros.model`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import JointState, MagneticField

from magcath_ros.model.so3 import quaternion_from_rotation, rotation_from_quaternion


def stamp_ns(stamp: Time) -> int:
    """A message stamp in integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def poses(positions: np.ndarray, rotations: np.ndarray) -> list[Pose]:
    """Poses (m, base frame) of positions (K, 3) and rotations (K, 3, 3)."""
    quaternions = quaternion_from_rotation(rotations)
    out = []
    for p, q in zip(positions.tolist(), quaternions.tolist(), strict=True):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = p
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
        out.append(pose)
    return out


def pose_stamped(position: np.ndarray, rotation: np.ndarray, frame_id: str, stamp: Time) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.pose = poses(position[None], rotation[None])[0]
    return msg


def path(positions: np.ndarray, rotations: np.ndarray, frame_id: str, stamp: Time) -> Path:
    """A nav_msgs/Path of the segment end points, clamp to tip."""
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    quaternions = quaternion_from_rotation(rotations)
    items = []
    for p, q in zip(positions.tolist(), quaternions.tolist(), strict=True):
        item = PoseStamped()  # filled in place: one message per pose, no temporary Pose
        item.header = msg.header
        position, orientation = item.pose.position, item.pose.orientation
        position.x, position.y, position.z = p
        orientation.x, orientation.y, orientation.z, orientation.w = q
        items.append(item)
    msg.poses = items
    return msg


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
