"""Node ``catheter_scanner_sim``: the catheter as built, its amplifiers and the MRI tip tracking, simulated.

Adapts :class:`magcath_ros.control.ScannerSim` to ROS topics; no simulation logic here.
It stands in for the real set-up so that the closed loop can be run and tested without a
scanner: the catheter it simulates is its own description (``catheter_file``, default
the installed ``msg_config/prototype_as_built.yaml``) at a fine N (``segments``).

Subscribes:
    ``coil_currents_cmd`` (sensor_msgs/JointState, ``effort`` = A): the amplifiers'
    command, which only the coil supervisor publishes. A message may name a subset of the
    coils; the others keep their command. Currents beyond a coil's limit are clipped (the
    amplifiers' limit), with a warning. While more than one publisher is matched on it,
    the currents are zero and a warning says so: two commanders are one too many.

Publishes (frame = base frame):
    ``coil_currents`` (sensor_msgs/JointState): the currents the amplifiers deliver
    (first-order lag ``current_time_constant``), while they change (every
    ``currents_period``) and every ``field_period``; stamped now.
    ``magnetic_field`` (sensor_msgs/MagneticField): the parameter ``field`` (T), at
    start and every ``field_period``.
    ``catheter/measured_tip`` (geometry_msgs/PoseStamped): the tracked tip (m), one per
    image at ``frame_rate``, ``latency_frames`` frame periods late, stamped with the image
    time, with Gaussian noise ``tracking_noise`` (m) per axis. Orientation is not
    tracked: identity.
    ``catheter/measured_path`` (nav_msgs/Path, with ``publish_measured_path``): the
    centreline picked on each image as in the sample sessions (x-z image plane,
    ``path_points`` points on ``path_pixel`` pixels), same stamp and latency.
    ``catheter/measured_markers`` (visualization_msgs/MarkerArray, transient-local): the
    measured tip as a sphere and the measured path as a line, each image, built only
    while someone subscribes (RViz, Foxglove, the recorder).
    ``catheter/true_tip`` (geometry_msgs/PoseStamped; empty ``true_tip_topic``: off):
    the simulated catheter's noise-free tip, for evaluation only (a real scanner does not
    know it): with ``dynamics``, at ``true_tip_rate`` (stamped on the integration grid,
    which holds the image times when its step divides the frame period); without, the
    tip in each image. Its keep-last depth is at least one second of samples: a sim that
    falls behind publishes the samples it owes in one burst, and a shallower history would
    drop some of them before a slow subscriber (the recorder) has them.

With ``dynamics`` (default) the catheter moves in water between images under the
delivered currents (:mod:`magcath_ros.model.dynamics`, steps of ``dynamics_step``), and
each image shows it at its instant, or averaged over the ``acquisition_time`` before it;
``dynamics: false`` is the quasi-static simulator, each image the equilibrium of the
currents at its instant.

With ``images``:
``mri/image`` (sensor_msgs/Image ``32FC1``), one magnitude image per planned slice
(``slices``, :mod:`.slice_parameters`) of each frame, rendered from the as-built shape
and the currents delivered at the image time (:mod:`magcath_ros.control.scanner_images`;
with ``dynamics`` the moving catheter at that instant, which needs ``acquisition_time``
0: an image averaged over a window is refused at start),
frame_id = the slice, stamped with the image time, delivered with the frame; and
``mri/slice_plan`` (std_msgs/String, latched) at start. The plan can be changed while it
runs, as an interventionalist moves the slices: a plan on ``mri/slice_plan_request``
(std_msgs/String, the same JSON; the slice follower's) replaces the slices of its
frame_ids (others join the plan), for the images acquired from its arrival on; the
simulator then publishes the whole new plan on ``mri/slice_plan`` with that time as its
``from_ns``, before any image of it. A bad request is refused with a warning and the
plan holds. The ideal ``measured_tip`` and ``measured_path`` are off with images (the
tracker node measures them from the images) unless ``ideal_tracking_with_images``.

Inputs are reliable, volatile, keep-last ``qos_depth``; so are the outputs. Seeded
(``seed``): the same commands at the same times give the same frames.

Run with ``magcath scanner-sim``, ``scanner_sim`` or ``python -m magcath_ros.nodes.scanner_sim``,
parameters from ``--ros-args --params-file msg_config/scanner_sim.yaml``.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState, MagneticField
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from magcath_ros.control import ScannerConfig, ScannerSim, TrackingFrame
from magcath_ros.control.scanner_images import ImagingConfig, ScannerImages
from magcath_ros.control.tracking import Picking
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.names import SCANNER_SIM_NODE
from magcath_ros.nodes import conversions, markers, slice_parameters
from magcath_ros.nodes.common import (
    ParameterSpec,
    ReasonThrottle,
    declare_read_only,
    input_qos,
    node_help,
    state_qos,
)
from magcath_ros.nodes.images import image_msg
from magcath_ros.nodes.process import console_main
from magcath_ros.resources import share_path

NODE_NAME = SCANNER_SIM_NODE
AS_BUILT = "msg_config/prototype_as_built.yaml"
_TICK_S = 0.005  # s: how often the node checks for frames due and for changing currents

_DOUBLE, _INTEGER = ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER
_STRING, _BOOL = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_BOOL

#: The simulator's parameters (read-only).
PARAMETERS: tuple[ParameterSpec, ...] = (
    ("catheter_file", "", f"the simulated catheter's YAML (empty: the installed {AS_BUILT})", _STRING),
    ("segments", 100, "number of segments N of the simulated catheter", _INTEGER),
    ("scheme", "midpoint", "discretisation scheme: 'midpoint' or 'paper'", _STRING),
    ("rtol", 1e-10, "solver residual tolerance, relative to the largest moment", _DOUBLE),
    ("max_iterations", 200, "Newton iterations allowed per solve", _INTEGER),
    ("base_frame", "catheter_base", "frame of the clamp: every output uses it", _STRING),
    ("field", [-3.0, 0.0, 0.0], "T: the scanner's field in the base frame", ParameterType.PARAMETER_DOUBLE_ARRAY),
    ("frame_rate", 5.0, "Hz: tracking images per second", _DOUBLE),
    ("latency_frames", 1, "frame periods from an image to its tracked tip", _INTEGER),
    ("tracking_noise", 5e-4, "m: standard deviation of the tracked tip, per axis", _DOUBLE),
    ("current_time_constant", 0.02, "s: the amplifiers' first-order lag", _DOUBLE),
    ("seed", 0, "seed of the tracking noise", _INTEGER),
    ("dynamics", True, "the catheter moves in water between images (false: each image is the equilibrium)", _BOOL),
    ("dynamics_step", 0.01, "s: the dynamics' integration step", _DOUBLE),
    ("acquisition_time", 0.0, "s: the window an image averages the moving shape over (0: an instant)", _DOUBLE),
    ("true_tip_rate", 50.0, "Hz: true tip samples while dynamics is on", _DOUBLE),
    ("publish_measured_path", True, "pick the centreline on each image too", _BOOL),
    ("path_points", 19, "points picked per image, clamp to tip", _INTEGER),
    ("path_pixel", 2.19e-3, "m: the image's in-plane pixel", _DOUBLE),
    ("command_topic", "coil_currents_cmd", "input sensor_msgs/JointState (effort = A)", _STRING),
    ("currents_topic", "coil_currents", "output sensor_msgs/JointState: the delivered currents (A)", _STRING),
    ("field_topic", "magnetic_field", "output sensor_msgs/MagneticField (T)", _STRING),
    ("measured_tip_topic", "catheter/measured_tip", "output geometry_msgs/PoseStamped: the tracked tip", _STRING),
    ("measured_path_topic", "catheter/measured_path", "output nav_msgs/Path: the picked centreline", _STRING),
    ("true_tip_topic", "catheter/true_tip", "output geometry_msgs/PoseStamped: the noise-free tip (empty: off)",
     _STRING),
    ("markers_topic", "catheter/measured_markers",
     "output visualization_msgs/MarkerArray: the measured tip and path (built only while subscribed)", _STRING),
    ("currents_period", 0.02, "s between two coil_currents while the currents change", _DOUBLE),
    ("field_period", 0.5, "s between two magnetic_field (and coil_currents) messages", _DOUBLE),
    ("qos_depth", 10, "keep-last depth of the input and the outputs", _INTEGER),
    ("warn_throttle_period", 1.0, "s between two warnings of one kind", _DOUBLE),
    ("images", False, "render one MR image per planned slice of each frame (mri/image)", _BOOL),
    slice_parameters.SLICES_SPEC,
    ("image_shape", list(ImagingConfig().shape), "rows, columns of each image", ParameterType.PARAMETER_INTEGER_ARRAY),
    ("echo_time", ImagingConfig().echo_time, "s: the gradient echo's TE (ASSUMPTION: the paper gives none)", _DOUBLE),
    ("snr", ImagingConfig().snr, "the images' signal-to-noise ratio, water / noise sigma (ASSUMPTION)", _DOUBLE),
    ("ideal_tracking_with_images", False, "with images, still publish the ideal measured tip and path", _BOOL),
    ("image_topic", "mri/image", "output sensor_msgs/Image (32FC1): frame_id = slice, stamp = image time", _STRING),
    ("slice_plan_topic", "mri/slice_plan", "output std_msgs/String (latched): the slice plan (JSON)", _STRING),
    ("slice_plan_request_topic", "mri/slice_plan_request",
     "input std_msgs/String: a new slice plan (JSON) for the images from its arrival on", _STRING),
)  # fmt: skip


class ScannerSimNode(Node):
    """Adapts :class:`magcath_ros.control.ScannerSim` to ROS topics."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        declare_read_only(self, PARAMETERS)
        value = self._value
        self._base_frame = str(value("base_frame"))
        self._warn_throttle = ReasonThrottle(float(value("warn_throttle_period")))
        self._currents_period = float(value("currents_period"))
        self._field_period = float(value("field_period"))
        for name in ("currents_period", "field_period"):
            if not (np.isfinite(value(name)) and value(name) > 0.0):
                raise ValueError(f"{name} must be > 0 s, not {value(name)}")
        catheter_file = value("catheter_file") or str(share_path(AS_BUILT))
        model = DeflectionModel(
            load_catheter(catheter_file), int(value("segments")), str(value("scheme")),
            rtol=float(value("rtol")), max_iterations=int(value("max_iterations")),
        )  # fmt: skip
        model.load_kernels()  # now, not in the first image's latency
        config = ScannerConfig(
            field=tuple(float(b) for b in value("field")),
            frame_rate=float(value("frame_rate")),
            latency_frames=int(value("latency_frames")),
            tracking_noise=float(value("tracking_noise")),
            current_time_constant=float(value("current_time_constant")),
            seed=int(value("seed")),
            measured_path=bool(value("publish_measured_path")),
            picking=_picking(int(value("path_points")), float(value("path_pixel"))),
            dynamics=bool(value("dynamics")),
            dynamics_step=float(value("dynamics_step")),
            acquisition_time=float(value("acquisition_time")),
            true_tip_rate=float(value("true_tip_rate")),
        )
        self.sim = ScannerSim(model, config)  # with dynamics, its kernels loaded too
        self.imager = _imager(self, model, config.seed)
        self._ideal = self.imager is None or bool(value("ideal_tracking_with_images"))
        self._start_ns = self.get_clock().now().nanoseconds  # time 0: the simulator is ready
        self._index = {name: i for i, name in enumerate(model.coil_names)}
        self._command = np.zeros(len(model.coil_names))
        self._published_currents: np.ndarray | None = None
        self._last_currents_time = -np.inf
        self.frames_published = 0
        self.commands = 0
        self.plan_changes = 0
        self._create_interfaces()
        self.get_logger().info(
            f"simulating {catheter_file} at N={model.segments}: {config.frame_rate:g} Hz, latency "
            f"{config.latency_frames} frame(s), tracking noise {config.tracking_noise * 1e3:g} mm, field "
            f"{list(config.field)} T, amplifier lag {config.current_time_constant:g} s, seed {config.seed}, "
            + (f"moving (dynamics step {config.dynamics_step:g} s)" if config.dynamics else "quasi-static")
        )

    def _value(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _create_interfaces(self) -> None:
        qos = input_qos(int(self._value("qos_depth")))
        self.currents_publisher = self.create_publisher(JointState, self._value("currents_topic"), qos)
        self.field_publisher = self.create_publisher(MagneticField, self._value("field_topic"), qos)
        self.tip_publisher = None  # with images the tracker node measures the tip
        if self._ideal:
            self.tip_publisher = self.create_publisher(PoseStamped, self._value("measured_tip_topic"), qos)
        self.path_publisher = None
        self.image_publisher = None
        if self.imager is not None:
            self.image_publisher = self.create_publisher(Image, self._value("image_topic"), qos)
            self.plan_publisher = self.create_publisher(String, self._value("slice_plan_topic"),
                                                        slice_parameters.plan_qos())  # fmt: skip
            self.plan_publisher.publish(slice_parameters.plan_message(self.imager.plan))
            self._plan_request_sub = self.create_subscription(
                String, self._value("slice_plan_request_topic"), self._on_plan_request, qos
            )
        if self.sim.config.measured_path and self._ideal:
            self.path_publisher = self.create_publisher(PathMsg, self._value("measured_path_topic"), qos)
        self.true_tip_publisher = None
        if self._value("true_tip_topic"):
            one_second = input_qos(max(int(self._value("qos_depth")), math.ceil(self.sim.config.true_tip_rate)))
            self.true_tip_publisher = self.create_publisher(PoseStamped, self._value("true_tip_topic"), one_second)
        self.markers_publisher = self.create_publisher(MarkerArray, self._value("markers_topic"), state_qos())
        self._command_sub = self.create_subscription(JointState, self._value("command_topic"), self._on_command, qos)
        self._tick_timer = self.create_timer(_TICK_S, self._on_tick)
        self._field_timer = self.create_timer(self._field_period, self._publish_state)
        self._publish_state()

    # -- time: seconds since the node started, on the node's clock

    def _now(self) -> float:
        return (self.get_clock().now().nanoseconds - self._start_ns) / 1e9

    def _stamp(self, t: float) -> Any:
        return conversions.time_msg(self._start_ns + round(t * 1e9))

    # -- input

    def _on_command(self, msg: JointState) -> None:
        if self._too_many_commanders():
            return
        try:
            update = conversions.currents_update(msg, self.sim.coil_names)
        except ValueError as exc:
            self._warn("command", f"rejected a command on {self._command_sub.topic_name}: {exc}")
            return
        for name, current in update.items():
            self._command[self._index[name]] = current
        applied = self.sim.command(self._command, self._now())
        self.commands += 1
        if not np.array_equal(applied, self._command):
            beyond = [n for n, c, a in zip(self.sim.coil_names, self._command, applied, strict=True) if c != a]
            self._warn("clipped", f"command beyond the coils' limits clipped by the amplifiers: {beyond}")

    def _on_plan_request(self, msg: String) -> None:
        """A new plan for the images acquired from now on (module docstring)."""
        assert self.imager is not None  # subscribed only with images
        now = self._now()
        try:
            requested = {s.frame_id: s for s in slice_parameters.plan_from_text(msg.data)}
            current = self.imager.plan
            merged = [requested.pop(s.frame_id, s) for s in current] + list(requested.values())
            if tuple(merged) == current:
                return
            plan = self.imager.replan(merged, now)
        except ValueError as exc:
            self._warn("plan", f"refused the slice plan on {self._plan_request_sub.topic_name}: {exc}; "
                               "the plan holds")  # fmt: skip
            return
        from_ns = self._start_ns + round(now * 1e9)
        self.plan_publisher.publish(slice_parameters.plan_message(plan, from_ns))
        self.plan_changes += 1
        self.get_logger().info(
            f"slice plan changed for the images from {now:.3f} s on: "
            + ", ".join(
                f"{s.frame_id} {1e3 * float(np.dot(s.origin, s.normal)):.2f} mm along {s.normal.tolist()}" for s in plan
            )
        )

    def _too_many_commanders(self) -> bool:
        """With more than one publisher matched on the command topic, zero the currents (and warn)."""
        publishers = self._command_sub.get_publisher_count()
        if publishers <= 1:
            return False
        if self._command.any():
            self._command[:] = 0.0
            self.sim.command(self._command, self._now())
        self._warn("commanders", f"{publishers} publishers on {self._command_sub.topic_name}: only the coil "
                                 "supervisor may command the amplifiers; currents zero until one is left")  # fmt: skip
        return True

    def _warn(self, kind: str, message: str) -> None:
        """A warning, at most one per ``warn_throttle_period`` of each kind."""
        if self._warn_throttle.due(kind):
            self.get_logger().warning(message)

    # -- output

    def _on_tick(self) -> None:
        self._too_many_commanders()
        now = self._now()
        for frame in self.sim.advance(now):
            self._publish_frame(frame)
        if self.true_tip_publisher is not None:
            for t, tip in self.sim.true_tips():
                pose = conversions.pose_stamped(tip, np.eye(3), self._base_frame, self._stamp(t))
                self.true_tip_publisher.publish(pose)
        if now - self._last_currents_time >= self._currents_period:
            applied = self.sim.applied_currents(now)
            if self._published_currents is None or np.max(np.abs(applied - self._published_currents)) > 1e-6:
                self._publish_currents(applied, now)

    def _publish_frame(self, frame: TrackingFrame) -> None:
        if not frame.converged:
            self._warn("solve", f"image {frame.index}: the simulated catheter did not converge ({frame.message}); "
                                "no measurement published")  # fmt: skip
            return
        stamp, identity = self._stamp(frame.image_time), np.eye(3)
        if self.imager is not None and self.image_publisher is not None:
            for frame_id, pixels in self.imager.images(frame, self.sim.field).items():
                self.image_publisher.publish(image_msg(pixels, frame_id, stamp))
        if self.tip_publisher is not None:
            self.tip_publisher.publish(conversions.pose_stamped(frame.measured_tip, identity, self._base_frame, stamp))
        if self.path_publisher is not None and frame.measured_path is not None:
            rotations = np.broadcast_to(identity, (len(frame.measured_path), 3, 3))
            self.path_publisher.publish(conversions.path(frame.measured_path, rotations, self._base_frame, stamp))
        if self.true_tip_publisher is not None and self.sim.moving is None:
            self.true_tip_publisher.publish(conversions.pose_stamped(frame.true_tip, identity, self._base_frame, stamp))
        if self._ideal and self.markers_publisher.get_subscription_count() > 0:  # built only while someone watches
            self.markers_publisher.publish(
                markers.measured_markers(frame.measured_tip, frame.measured_path, self._base_frame, stamp)
            )
        self.frames_published += 1

    def _publish_currents(self, currents: np.ndarray, now: float) -> None:
        msg = JointState(name=list(self.sim.coil_names), effort=[float(c) for c in currents])
        msg.header.stamp = self._stamp(now)
        msg.header.frame_id = self._base_frame
        self.currents_publisher.publish(msg)
        self._published_currents = currents.copy()
        self._last_currents_time = now

    def _publish_state(self) -> None:
        """The field, and the delivered currents, for subscribers that joined since."""
        now = self._now()
        msg = MagneticField()
        msg.header.stamp = self._stamp(now)
        msg.header.frame_id = self._base_frame
        msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (float(b) for b in self.sim.field)
        self.field_publisher.publish(msg)
        self._publish_currents(self.sim.applied_currents(now), now)


def _imager(node: Node, model: DeflectionModel, seed: int) -> ScannerImages | None:
    """The images of the node's parameters (``images``, ``slices``, ...), or ``None`` without images."""
    plan = slice_parameters.declare_slices(node)
    if not node.get_parameter("images").value:
        return None
    if node.get_parameter("dynamics").value and float(node.get_parameter("acquisition_time").value) > 0.0:
        raise ValueError(
            "images: true with dynamics needs acquisition_time: 0: the moving catheter is rendered at the"
            " acquisition instant, not averaged over a window (-p acquisition_time:=0.0)"
        )
    shape = tuple(int(n) for n in node.get_parameter("image_shape").value)
    config = ImagingConfig(
        slices=plan, shape=shape, echo_time=float(node.get_parameter("echo_time").value),  # type: ignore[arg-type]
        snr=float(node.get_parameter("snr").value), seed=seed,
    )  # fmt: skip
    return ScannerImages(model, config)


def _picking(points: int, pixel: float) -> Picking:
    """The sample sessions' picking (one pixel RMS in the plane) on ``points`` points and ``pixel`` m pixels."""
    default = Picking()
    if not (np.isfinite(pixel) and pixel > 0.0):
        raise ValueError(f"path_pixel must be > 0 m, not {pixel}")
    return Picking(picks=points, pixel=pixel, noise=default.noise * pixel / default.pixel)


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``magcath scanner-sim`` takes only ROS arguments (``--ros-args --params-file F``)."""
    parser.epilog = node_help(NODE_NAME, PARAMETERS, "msg_config/scanner_sim.yaml")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Spin the simulator until Ctrl-C or shutdown."""
    del args
    return slice_parameters.run_node_with_slices(
        "scanner-sim", NODE_NAME, ros_args, lambda context: ScannerSimNode(context=context)
    )


def main() -> None:
    """Console script ``scanner_sim``."""
    console_main("scanner_sim", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
