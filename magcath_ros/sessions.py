"""Experiment sessions: MCAP files of current steps, each with a measured centreline.

An experiment session (Section V-A of Liu et al.) is a recorded MCAP file (this
package's recorder format, :mod:`magcath_ros.bag.mcap_io`) with the topics

* ``coil_currents`` (sensor_msgs/JointState: ``name`` = coils, ``effort`` = A),
* ``magnetic_field`` (sensor_msgs/MagneticField, T, in the base frame),
* ``catheter/measured_path`` (nav_msgs/Path, m, base frame): the centreline picked
  on the MR image of one step, clamp first, tip last (Section IV-D). Orientations
  are not measured and not used.

Each ``catheter/measured_path`` message closes one *step*: its inputs are the coil
currents accumulated from every ``coil_currents`` message logged before it (a
JointState may name a subset of the coils; coils never named carry 0 A) and the last
``magnetic_field`` before it. Topic names match with or without the leading ``/``.

Every problem is a ``ValueError`` naming the file: not an MCAP file, truncated,
another profile (from :class:`~magcath_ros.bag.mcap_io.SessionReader`), a missing
topic (in particular no measured shape), an unknown coil name, a field in another
frame, a measured path before any input. A missing file is ``FileNotFoundError``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magcath_ros.bag.mcap_io import SessionReader, SessionWriter, deserialize

CURRENTS_TOPIC = "coil_currents"
FIELD_TOPIC = "magnetic_field"
MEASURED_TOPIC = "catheter/measured_path"
PATH_TOPIC = "catheter/path"
TIP_TOPIC = "catheter/tip"
BASE_FRAME = "catheter_base"
_TYPES = {
    CURRENTS_TOPIC: "sensor_msgs/msg/JointState",
    FIELD_TOPIC: "sensor_msgs/msg/MagneticField",
    MEASURED_TOPIC: "nav_msgs/msg/Path",
}


@dataclass(frozen=True)
class SessionStep:
    """One current step: the inputs in force and the measured centreline (SI, base frame)."""

    index: int
    stamp_ns: int  # log time of the measured path
    currents: Mapping[str, float]  # A, every coil of the catheter
    field: np.ndarray  # (3,) T
    measured: np.ndarray  # (K, 3) m, clamp to tip

    def current_vector(self, coil_names: Sequence[str]) -> np.ndarray:
        """Currents (A) in ``coil_names`` order."""
        return np.array([self.currents.get(name, 0.0) for name in coil_names])

    @property
    def is_rest(self) -> bool:
        """No current in any coil: the rest shape (Index 0 of Table I)."""
        return all(v == 0.0 for v in self.currents.values())


@dataclass(frozen=True)
class Session:
    """A session file read into its steps, in time order."""

    name: str  # the file's stem, e.g. "case_1a"
    path: Path
    steps: tuple[SessionStep, ...]
    base_frame: str = BASE_FRAME
    topics: Mapping[str, str] = field(default_factory=dict)  # recorded name -> type

    @property
    def rest_index(self) -> int | None:
        """Index of the first rest step, ``None`` if no step is at zero current."""
        return next((s.index for s in self.steps if s.is_rest), None)


def _normal(topic: str) -> str:
    return topic.lstrip("/")


def read_session(path: str | Path, coil_names: Sequence[str], base_frame: str = BASE_FRAME) -> Session:
    """Read an experiment session into its steps (see the module docstring).

    ``coil_names`` are the catheter's coils (``Catheter.coil_names``); a JointState
    naming another coil is an error.
    """
    from magcath_ros.nodes import conversions

    path = Path(path)
    reader = SessionReader(path)
    recorded = {_normal(name): info for name, info in reader.topics.items()}
    topic_list = sorted(reader.topics) or ["none"]
    for topic, type_name in _TYPES.items():
        info = recorded.get(topic)
        if info is None:
            what = "no measured shape" if topic == MEASURED_TOPIC else f"no {topic} input"
            raise ValueError(
                f"{path}: {what}: topic /{topic} ({type_name}) is not in the session "
                f"(topics: {', '.join(topic_list)}); evaluate and fit need sessions with measured centrelines"
            )
        if info.type_name != type_name:
            raise ValueError(f"{path}: topic /{topic} has type {info.type_name}, expected {type_name}")
    if recorded[MEASURED_TOPIC].message_count == 0:
        raise ValueError(f"{path}: no measured shape: topic /{MEASURED_TOPIC} has no messages")

    currents = dict.fromkeys(coil_names, 0.0)
    field_t: np.ndarray | None = None
    seen_currents = False
    steps: list[SessionStep] = []
    wanted = [name for name in reader.topics if _normal(name) in _TYPES]
    for raw in reader.messages(wanted):
        topic = _normal(raw.topic)
        where = f"{path}: /{topic} at log time {raw.log_time_ns} ns"
        try:
            msg = deserialize(raw)
            if topic == CURRENTS_TOPIC:
                currents.update(conversions.currents_update(msg, coil_names))
                seen_currents = True
            elif topic == FIELD_TOPIC:
                field_t = conversions.field_vector(msg, base_frame)
            else:
                steps.append(_step(len(steps), raw.log_time_ns, msg, currents, field_t, seen_currents, base_frame))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    return Session(
        name=path.stem,
        path=path,
        steps=tuple(steps),
        base_frame=base_frame,
        topics={name: info.type_name for name, info in reader.topics.items()},
    )


def _step(
    index: int,
    stamp_ns: int,
    msg: Any,
    currents: Mapping[str, float],
    field_t: np.ndarray | None,
    seen_currents: bool,
    base_frame: str,
) -> SessionStep:
    from magcath_ros.nodes import conversions

    if not seen_currents:
        raise ValueError("a measured shape before any coil_currents message: its step has no inputs")
    if field_t is None:
        raise ValueError("a measured shape before any magnetic_field message: its step has no field")
    if msg.header.frame_id != base_frame:
        raise ValueError(f"measured path in frame {msg.header.frame_id!r}, expected the base frame {base_frame!r}")
    positions, _ = conversions.pose_arrays(msg)
    if len(positions) < 2:
        raise ValueError(f"the measured path has {len(positions)} point(s); a shape needs at least 2")
    if not np.all(np.isfinite(positions)):
        raise ValueError("the measured path has non-finite points")
    return SessionStep(
        index=index, stamp_ns=stamp_ns, currents=dict(currents), field=field_t.copy(), measured=positions
    )


def read_sessions(
    paths: Iterable[str | Path], coil_names: Sequence[str], base_frame: str = BASE_FRAME
) -> list[Session]:
    """:func:`read_session` of each path; ``ValueError`` for two sessions of one name."""
    sessions = [read_session(p, coil_names, base_frame) for p in paths]
    names = [s.name for s in sessions]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"session names (file stems) repeat: {repeated}")
    return sessions


# -- writing ----------------------------------------------------------------------


@dataclass(frozen=True)
class StepRecord:
    """What :func:`write_session` records for one step (SI, base frame)."""

    currents: Mapping[str, float]  # A
    field: Sequence[float]  # T
    measured: np.ndarray  # (K, 3) m


def write_session(
    path: str | Path,
    steps: Sequence[StepRecord],
    coil_names: Sequence[str],
    *,
    base_frame: str = BASE_FRAME,
    start_ns: int = 1_700_000_000_000_000_000,
    step_s: float = 5.0,
    samples: int = 2,
    overwrite: bool = False,
) -> Path:
    """Write an experiment session: per step ``samples`` currents and field messages
    (1 s apart, the field 50 ms after the currents), then the measured path 3 s after
    the step began (the scanner waits for the vibrations to die down, Section IV-C).
    Deterministic: the stamps follow from ``start_ns``. Returns the file written; an
    existing file is a ``FileExistsError`` unless ``overwrite``."""
    from sensor_msgs.msg import JointState, MagneticField

    from magcath_ros.bag.cdr import serialize
    from magcath_ros.bag.msgdefs import type_name_of
    from magcath_ros.bag.qos import default_offered_yaml
    from magcath_ros.nodes.conversions import path as path_msg
    from magcath_ros.nodes.conversions import time_msg

    qos = default_offered_yaml()
    names = list(coil_names)
    out = Path(path)
    with SessionWriter(out, flush_interval_s=None, overwrite=overwrite) as writer:
        for k, step in enumerate(steps):
            t0 = start_ns + round(k * step_s * 1e9)
            for i in range(samples):
                t = t0 + i * 1_000_000_000
                cur = JointState()
                cur.header.stamp = time_msg(t)
                cur.name = names
                cur.effort = [float(step.currents.get(n, 0.0)) for n in names]
                fld = MagneticField()
                fld.header.stamp = time_msg(t + 50_000_000)
                fld.header.frame_id = base_frame
                fld.magnetic_field.x, fld.magnetic_field.y, fld.magnetic_field.z = (float(v) for v in step.field)
                for topic, msg, when in ((CURRENTS_TOPIC, cur, t), (FIELD_TOPIC, fld, t + 50_000_000)):
                    writer.add_topic(f"/{topic}", type_name_of(msg), qos)
                    writer.write(f"/{topic}", serialize(msg), when)
            t_scan = t0 + 3_000_000_000
            points = np.asarray(step.measured, dtype=float).reshape(-1, 3)
            measured = path_msg(points, np.broadcast_to(np.eye(3), (len(points), 3, 3)), base_frame, time_msg(t_scan))
            writer.add_topic(f"/{MEASURED_TOPIC}", type_name_of(measured), qos)
            writer.write(f"/{MEASURED_TOPIC}", serialize(measured), t_scan)
    return out


def session_data(session: Session, coil_names: Sequence[str]):
    """The session as :class:`magcath_ros.model.calibration.SessionData` (model coil order)."""
    from magcath_ros.model.calibration import Observation, SessionData

    return SessionData(
        name=session.name,
        steps=tuple(
            Observation(
                index=s.index,
                currents=s.current_vector(coil_names),
                field=s.field,
                measured=s.measured,
                is_rest=s.is_rest,
            )
            for s in session.steps
        ),
    )
