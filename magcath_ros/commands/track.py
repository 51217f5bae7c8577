"""``magcath track``: track every MR image of a recorded session; the measured shapes for evaluate and fit.

    magcath track SESSION.mcap [-o OUT.mcap] [--overwrite] [--config CATHETER] [--segments N] [--scheme S]

Reads the session's ``mri/image`` (sensor_msgs/Image ``32FC1``), ``mri/slice_plan``,
``coil_currents`` and ``magnetic_field`` in log order, groups the images into
acquisitions and tracks each with the currents delivered at its time, exactly as the
tracker node does (:class:`magcath_ros.control.acquisitions.Acquisitions`,
:class:`magcath_ros.imaging.tracker.Tracker` on the ``--config`` catheter). Without a
slice plan in the session the default coronal slice is assumed, and said.

Writes OUT: the session's messages without its images (and without any
``catheter/measured_*`` it had: they are replaced), plus for each tracked acquisition
``catheter/measured_path`` (nav_msgs/Path), ``catheter/measured_tip`` (PoseStamped) and
``catheter/measured_tip_cov`` (PoseWithCovarianceStamped), stamped with the image time
and logged when its last image was: the form ``magcath evaluate`` and ``magcath fit``
read (:mod:`magcath_ros.sessions`). So a session recorded with images is calibrated
without picking by hand. An acquisition the tracker cannot track is left out and
counted, with its reason.

OUT defaults to ``out/<session stem>_tracked.mcap`` (or the first free
``out/<stem>_tracked_<n>.mcap``); a name given with ``-o`` is refused if it exists, unless
``--overwrite``. Exit codes: 0 every acquisition tracked; 3 some could not be (the
output holds the others); 4 none could; 1 an error (one line on stderr); 2 usage.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from magcath_ros.bag.cdr import serialize
from magcath_ros.bag.mcap_io import SessionReader, SessionWriter, deserialize
from magcath_ros.bag.msgdefs import type_name_of
from magcath_ros.bag.qos import default_offered_yaml
from magcath_ros.commands.outputs import claim, fresh, numbered
from magcath_ros.commands.solve import add_model_arguments, read_catheter
from magcath_ros.control.acquisitions import Acquisition, Acquisitions
from magcath_ros.exit_codes import EXIT_ERROR, EXIT_FAILED, EXIT_OK, EXIT_UNSOUND
from magcath_ros.imaging.slices import CORONAL
from magcath_ros.imaging.tracker import Tracker
from magcath_ros.model import Catheter, DeflectionModel
from magcath_ros.nodes import conversions, slice_parameters
from magcath_ros.nodes.images import image_array
from magcath_ros.nodes.tracker import pose_with_covariance

CURRENTS_TOPIC = "coil_currents"
FIELD_TOPIC = "magnetic_field"
IMAGE_TOPIC = "mri/image"
PLAN_TOPIC = "mri/slice_plan"
TIP_TOPIC = "catheter/measured_tip"
PATH_TOPIC = "catheter/measured_path"
COV_TOPIC = "catheter/measured_tip_cov"
_REPLACED = ("catheter/measured_",)  # the session's own measured topics: the tracked ones replace them


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", type=Path, help="a session MCAP file with mri/image")
    add_model_arguments(parser)
    parser.add_argument(
        "-o", "--output", type=Path, default=None,
        help="the tracked session (default out/<stem>_tracked.mcap, or out/<stem>_tracked_<n>.mcap if taken)",
    )  # fmt: skip
    parser.add_argument("--overwrite", action="store_true", help="replace the -o file if it exists")
    parser.add_argument("--base-frame", default="catheter_base", help="the clamp's frame (default catheter_base)")
    parser.epilog = (
        "exit codes: 0 every acquisition tracked; 3 some could not be (left out, counted); 4 none could; "
        "1 error (one line on stderr); 2 usage error"
    )


def settle_output(args: argparse.Namespace) -> Path:
    """The output file: a given name checked, the default one fresh."""
    if args.output is not None:
        claim([args.output], args.overwrite)
        return args.output
    default = Path("out") / f"{args.session.stem}_tracked.mcap"
    return numbered(default, fresh(lambda n: [numbered(default, n)]))


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    del ros_args
    try:
        output = settle_output(args)
        catheter = read_catheter(args.config)
        summary = track_session(args.session, output, catheter, args.segments, args.scheme, args.base_frame)
    except (ValueError, OSError) as exc:
        print(f"magcath track: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(summary.text())
    if summary.tracked == 0:
        return EXIT_FAILED
    return EXIT_UNSOUND if summary.untracked else EXIT_OK


class TrackSummary:
    """What a run tracked: counts, the reasons of the acquisitions left out, the output."""

    def __init__(self, session: Path, output: Path, plan_note: str) -> None:
        self.session, self.output, self.plan_note = session, output, plan_note
        self.images = self.tracked = self.untracked = self.rejected = 0
        self.reasons: Counter[str] = Counter()
        self.confidences: list[float] = []

    def text(self) -> str:
        lines = [f"{self.session}: {self.images} image(s); {self.plan_note}"]
        lines.append(
            f"tracked {self.tracked} acquisition(s), could not track {self.untracked}, "
            f"rejected {self.rejected} image(s)"
        )
        if self.confidences:
            lines.append(f"confidence median {np.median(self.confidences):.3f}, min {min(self.confidences):.3f}")
        lines += [f"  not tracked x{n}: {reason}" for reason, n in self.reasons.most_common()]
        lines.append(f"wrote {self.output}" if self.tracked else f"wrote {self.output} (no measured shape in it)")
        return "\n".join(lines)


def track_session(
    session: Path, output: Path, catheter: Catheter, segments: int, scheme: str, base_frame: str
) -> TrackSummary:
    """Track ``session`` into ``output`` (module docstring); ``ValueError`` naming the
    session for one without images or with a bad message (no partial output is left)."""
    reader = SessionReader(session)
    topics = {name.lstrip("/"): info for name, info in reader.topics.items()}
    if IMAGE_TOPIC not in topics or topics[IMAGE_TOPIC].message_count == 0:
        raise ValueError(
            f"{session}: no images: topic /{IMAGE_TOPIC} (sensor_msgs/msg/Image) is not in the session or empty "
            f"(topics: {', '.join(sorted(reader.topics)) or 'none'})"
        )
    has_plan = PLAN_TOPIC in topics and topics[PLAN_TOPIC].message_count > 0
    note = "the session's slice plan" if has_plan else "no slice plan in the session: the default coronal slice"
    tracking = _SessionTracking(
        DeflectionModel(catheter, segments, scheme), base_frame, TrackSummary(session, output, note)
    )
    kept = [name for name in reader.topics if not name.lstrip("/").startswith(_REPLACED)]
    try:
        with SessionWriter(output, flush_interval_s=None, overwrite=True) as writer:
            tracking.writer = writer
            end_ns = 0
            for raw in reader.messages(kept):
                end_ns = raw.log_time_ns
                if raw.topic.lstrip("/") != IMAGE_TOPIC:
                    info = reader.topics[raw.topic]
                    writer.add_topic(raw.topic, info.type_name, info.offered_qos_profiles or default_offered_yaml())
                    writer.write(raw.topic, raw.data, raw.log_time_ns, raw.publish_time_ns)
                tracking.handle(raw, f"{session}: {raw.topic} at log time {raw.log_time_ns} ns")
            tracking.finish(end_ns)
    except ValueError:
        output.unlink(missing_ok=True)
        raise
    return tracking.summary


class _SessionTracking:
    """The tracker's inputs of a session, message by message, and the tracked shapes written."""

    def __init__(self, model: DeflectionModel, base_frame: str, summary: TrackSummary) -> None:
        self.model, self.base_frame, self.summary = model, base_frame, summary
        self.tracker = Tracker(model, (CORONAL,))
        self.acquisitions = Acquisitions(len(model.coil_names), self.tracker.slices.values())
        self.field: np.ndarray | None = None
        self.writer: SessionWriter | None = None

    def handle(self, raw: Any, where: str) -> None:
        topic = raw.topic.lstrip("/")
        if topic not in (IMAGE_TOPIC, PLAN_TOPIC, CURRENTS_TOPIC, FIELD_TOPIC):
            return
        try:
            msg = deserialize(raw)
            if topic == PLAN_TOPIC:
                self.acquisitions.add_plan(*slice_parameters.plan_update_from_text(msg.data))
            elif topic == CURRENTS_TOPIC:
                update = conversions.currents_update(msg, self.model.coil_names)
                by_index = {self.model.coil_names.index(coil): current for coil, current in update.items()}
                self.acquisitions.deliver(conversions.stamp_ns(msg.header.stamp), by_index)
            elif topic == FIELD_TOPIC:
                self.field = conversions.field_vector(msg, self.base_frame)
            else:
                self._image(msg, raw.log_time_ns)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    def _image(self, msg: Any, log_time_ns: int) -> None:
        self.summary.images += 1
        try:
            if self.field is None:
                raise ValueError("an image before any magnetic_field message")
            pixels = image_array(msg)
            done = self.acquisitions.add_image(msg.header.frame_id, conversions.stamp_ns(msg.header.stamp), pixels)
        except ValueError as exc:
            self.summary.rejected += 1
            self.summary.reasons[f"image rejected: {exc}"] += 1
            return
        for acquisition in done:
            self._track(acquisition, log_time_ns)

    def finish(self, log_time_ns: int) -> None:
        """Track the acquisitions still incomplete at the end of the session."""
        for acquisition in self.acquisitions.flush():
            self._track(acquisition, log_time_ns)

    def _track(self, acquisition: Acquisition, log_time_ns: int) -> None:
        assert self.field is not None and self.writer is not None  # images are taken only once a field is known
        if acquisition.slices != self.tracker.slices:
            self.tracker.join_plan(acquisition.slices.values())  # the plan it was taken in
        result = self.tracker.track(acquisition.images, acquisition.currents, self.field)
        values = (result.tip, result.tip_covariance, result.path) if result.ok else ()
        if not result.ok or not all(np.all(np.isfinite(np.asarray(v))) for v in values):
            self.summary.untracked += 1
            self.summary.reasons[result.reason if not result.ok else "non-finite result"] += 1
            return
        stamp, identity = conversions.time_msg(acquisition.stamp_ns), np.eye(3)
        tip = np.asarray(result.tip, dtype=float)
        path = np.asarray(result.path, dtype=float).reshape(-1, 3)
        frame = self.base_frame
        messages = (
            (PATH_TOPIC, conversions.path(path, np.broadcast_to(identity, (len(path), 3, 3)), frame, stamp)),
            (TIP_TOPIC, conversions.pose_stamped(tip, identity, frame, stamp)),
            (COV_TOPIC, pose_with_covariance(tip, np.asarray(result.tip_covariance), frame, stamp)),
        )
        for topic, msg in messages:
            self.writer.add_topic(f"/{topic}", type_name_of(msg), default_offered_yaml())
            self.writer.write(f"/{topic}", serialize(msg), int(log_time_ns))
        self.summary.tracked += 1
        self.summary.confidences.append(float(result.confidence))
