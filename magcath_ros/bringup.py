"""``magcath bringup``: the whole stack, one process per node, stopped by one Ctrl-C.

There is no ``ros2 launch`` on PyPI, so this starts the nodes as separate processes
(``python -m magcath_ros.cli <node> --ros-args --params-file <params-dir>/<node>.yaml``):

* ``supervisor``: the coil supervisor (``supervisor.yaml``), always: the only node that
  commands the amplifiers (``coil_currents_cmd``); the inverse or the feedback node requests
  (``coil_currents_request``);
* ``model``: the model node (``model_node.yaml``);
* ``inverse``: the inverse node (``inverse_node.yaml``), open loop; or, with ``--sim`` or
  ``--feedback`` (a measured tip is expected), in its place ``feedback``: the feedback
  node (``feedback_node.yaml``), which closes the loop on the measured tip. With ``--sim``
  (without ``--images``) the simulated catheter swings; unless ``--params-dir`` is given
  (then its files say), the feedback node gets the settings for a catheter that swings
  (:data:`~magcath_ros.presets.SWINGING_CATHETER`) and the simulator
  ``DYNAMIC_SEGMENTS`` = 40 segments, as in ``magcath demo --closed-loop``, as ``-p``
  overrides: at the node's 100 its real-time dynamics fall seconds behind on a 2-core
  machine beside the other nodes, and the feedback ignores its tips as stale;
* ``sim``, with ``--sim``: the scanner simulator (``scanner_sim.yaml``), which also
  publishes the field and the delivered currents;
* ``tracker``, with ``--sim --images``: the simulator renders MR images
  (``-p images:=true``, quasi-static: ``-p dynamics:=false``; the simulator renders the
  moving catheter too, but the feedback on its images meets the 1 mm target in 10 frames
  only with the swing damped, an option: docs/imaging_loop.md) and the catheter
  tracker (``tracker_node.yaml``) measures the tip in them for the feedback node, in place
  of the simulator's ideal tip sensor (the feedback node then takes a tip up to
  ``IMAGES_STALE_AFTER`` = 1 s old: the tracker's work adds to the latency), and
  ``follower``: the slice follower (``slice_follower.yaml``), which moves the simulator's
  slices through each new target, and through the model node's tip when the tracker has
  lost the catheter; with ``--sagittal`` the simulator and the tracker image the default
  coronal and sagittal slices (:func:`two_slice_overrides`); with ``--void-pattern`` the
  tracker fits the voids' pixels too (``-p void_pattern:=true``: one slice then meets the
  1 mm target too, at several times the tracker's time per image; docs/imaging_loop.md);
* ``igtl``, with ``--igtl``: the OpenIGTLink bridge (``igtl_bridge.yaml``), for 3D Slicer;
* ``foxglove``, with ``--foxglove``: the Foxglove WebSocket server (``foxglove_bridge.yaml``);
* ``record``, with ``--record FILE``: the recorder (every topic of the package), started
  first and stopped after every other node has exited, so that it records the whole
  session.

Discovery: the nodes run with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (only this
machine's participants), unless ``--discovery-range SUBNET``; ``--static-peers 'HOST;HOST'``
(Jazzy's ``ROS_STATIC_PEERS``) adds the hosts named, e.g. a scanner on another machine.

Every line a node writes is printed prefixed by its name (``[inverse] ...``). Ctrl-C
(SIGINT) or SIGTERM stops every node with SIGINT (the recorder last, once the others
have exited; it closes its file), then SIGTERM and SIGKILL for any that does not exit
within ``--stop-timeout`` s. A node that exits by itself is reported and stops the
rest; the exit status is then 1. Exit status 0 after a clean stop, 1 when a node
failed, 2 for a missing parameter file, ``--images`` without ``--sim`` or ``--sagittal`` or
``--void-pattern`` without ``--images``.

    magcath bringup [--sim [--images [--sagittal] [--void-pattern]]] [--record FILE] [--params-dir DIR]
                    [--feedback] [--igtl] [--foxglove] [--stop-timeout S]
                    [--discovery-range LOCALHOST|SUBNET] [--static-peers 'HOST;HOST']
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from magcath_ros.presets import DYNAMIC_SEGMENTS, SWINGING_CATHETER
from magcath_ros.resources import share_path

_PR_SET_PDEATHSIG = 1  # prctl option: a signal for the child when its parent dies (Linux)
RECORDER = "record"  # the recorder's name in the stack (and its log prefix)
IMAGES_STALE_AFTER = 1.0  # s: the feedback's stale_after with --images (rendering and tracking add to the latency)


@dataclass
class NodeProcess:
    """One node of the stack: its name (the log prefix), command line and process."""

    name: str
    argv: list[str]
    process: subprocess.Popen | None = None
    reader: threading.Thread | None = None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``magcath bringup``."""
    parser.add_argument("--sim", action="store_true", help="start the scanner simulator too (feedback on)")
    parser.add_argument("--images", action="store_true",
                        help="with --sim: the simulator renders MR images, the tracker node measures the tip in "
                             "them (tracker_node.yaml) and the slice follower moves the slices through each target "
                             "(slice_follower.yaml)")  # fmt: skip
    parser.add_argument("--sagittal", action="store_true",
                        help="with --images: a sagittal slice (y-z through the clamp) beside the coronal one, for "
                             "the simulator and the tracker; the default plan of both replaces their files' (two "
                             "slices through the target meet the 1 mm target: docs/imaging_loop.md)")  # fmt: skip
    parser.add_argument("--void-pattern", action="store_true",
                        help="with --images: the tracker fits the voids' pixels too, which finds the tip "
                             "across one slice (slower per image: docs/imaging_loop.md)")  # fmt: skip
    parser.add_argument("--record", type=Path, default=None, metavar="FILE", help="record every topic to FILE")
    parser.add_argument("--params-dir", type=Path, default=None, metavar="DIR",
                        help="where supervisor.yaml, model_node.yaml, inverse_node.yaml, feedback_node.yaml, "
                             "scanner_sim.yaml, tracker_node.yaml, slice_follower.yaml, igtl_bridge.yaml, "
                             "foxglove_bridge.yaml are (default: the installed msg_config)")  # fmt: skip
    parser.add_argument("--feedback", action="store_true",
                        help="close the loop on a measured tip: the feedback node instead of the inverse node "
                             "(implied by --sim)")  # fmt: skip
    parser.add_argument("--igtl", action="store_true", help="start the OpenIGTLink bridge too (3D Slicer)")
    parser.add_argument("--foxglove", action="store_true", help="start the Foxglove WebSocket server too")
    parser.add_argument("--stop-timeout", type=float, default=10.0, help="s a node gets to stop (default 10)")
    parser.add_argument(
        "--discovery-range",
        choices=("LOCALHOST", "SUBNET"),
        default="LOCALHOST",
        help="ROS_AUTOMATIC_DISCOVERY_RANGE of the nodes (default LOCALHOST: this machine only)",
    )
    parser.add_argument(
        "--static-peers",
        default="",
        metavar="'HOST;HOST'",
        help="ROS_STATIC_PEERS of the nodes: hosts to discover beyond the range (a remote scanner)",
    )


def _params(directory: Path | None, name: str) -> Path:
    path = (directory / name) if directory is not None else share_path(f"msg_config/{name}")
    if not path.is_file():
        raise FileNotFoundError(f"no parameter file {path}")
    return path


def plan(args: argparse.Namespace, ros_args: list[str]) -> list[NodeProcess]:
    """The nodes to start, in start order; ``FileNotFoundError`` for a missing parameter file,
    ``ValueError`` for ``--images`` without ``--sim``."""
    python = [sys.executable, "-u", "-m", "magcath_ros.cli"]

    def node(name: str, command: str, params: str, *extra: str) -> NodeProcess:
        path = _params(args.params_dir, params)
        return NodeProcess(name, [*python, command, "--ros-args", "--params-file", str(path), *extra, *ros_args[1:]])

    nodes = []
    if args.record is not None:
        nodes.append(NodeProcess(RECORDER, [*python, "record", "-o", str(args.record), *ros_args]))
    if args.images and not args.sim:
        raise ValueError("--images needs --sim: the simulated scanner renders the images")
    if args.sagittal and not args.images:
        raise ValueError("--sagittal needs --images: it adds a slice to the simulator's images")
    if args.void_pattern and not args.images:
        raise ValueError("--void-pattern needs --images: it is the tracker's")
    plan_overrides = two_slice_overrides() if args.sagittal else []
    if args.sim:
        # images: quasi-static by choice (docs/imaging_loop.md, "On the moving catheter")
        images = ["-p", "images:=true", "-p", "dynamics:=false"] if args.images else []
        moving = ["-p", f"segments:={DYNAMIC_SEGMENTS}"] if _swinging(args) else []
        nodes.append(node("sim", "scanner-sim", "scanner_sim.yaml", *images, *moving, *plan_overrides))
    if args.images:
        pixels = ["-p", "void_pattern:=true"] if args.void_pattern else []
        nodes.append(node("tracker", "tracker", "tracker_node.yaml", *plan_overrides, *pixels))
        nodes.append(node("follower", "slice-follower", "slice_follower.yaml"))
    nodes.append(node("supervisor", "supervisor", "supervisor.yaml"))
    nodes.append(node("model", "model-node", "model_node.yaml"))
    if args.sim or args.feedback:
        # With images the tracker's work adds to the scanner's latency: a tip is up to a second old.
        stale = ["-p", f"stale_after:={IMAGES_STALE_AFTER}"] if args.images else []
        swinging = swinging_overrides() if _swinging(args) else []
        nodes.append(node("feedback", "feedback", "feedback_node.yaml", *stale, *swinging))
    else:
        nodes.append(node("inverse", "inverse-node", "inverse_node.yaml"))
    if args.igtl:
        nodes.append(node("igtl", "igtl", "igtl_bridge.yaml"))
    if args.foxglove:
        nodes.append(node("foxglove", "foxglove", "foxglove_bridge.yaml"))
    return nodes


def _swinging(args: argparse.Namespace) -> bool:
    """Whether the stack gets the settings for a swinging catheter (the module docstring)."""
    return args.sim and not args.images and args.params_dir is None


def two_slice_overrides() -> list[str]:
    """``-p name:=value`` of the plan of the default coronal and sagittal slices (``--sagittal``), for the
    simulator and the tracker alone: every other node refuses parameters it does not declare. Imported
    here, not at the top: the launcher itself needs neither numpy nor rclpy."""
    from magcath_ros.imaging.slices import CORONAL, SAGITTAL
    from magcath_ros.nodes.slice_parameters import slice_parameters

    out = []
    for name, value in slice_parameters((CORONAL, SAGITTAL)).items():
        text = f"[{', '.join(str(v) for v in value)}]" if isinstance(value, list) else str(value)
        out += ["-p", f"{name}:={text}"]
    return out


def swinging_overrides() -> list[str]:
    """``-p name:=value`` for each of the settings for a catheter that swings."""
    out = []
    for name, value in SWINGING_CATHETER.items():
        out += ["-p", f"{name}:={str(value).lower() if isinstance(value, bool) else value}"]
    return out


def discovery_environment(args: argparse.Namespace) -> dict[str, str]:
    """The nodes' discovery variables: the range, and the static peers if given."""
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": args.discovery_range}
    if args.static_peers:
        env["ROS_STATIC_PEERS"] = args.static_peers
    return env


def _die_with_parent() -> None:
    """In the child: SIGTERM when bringup dies, however it dies (Linux; elsewhere a no-op)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class Stack:
    """The running processes, their prefixed logs, and stopping them."""

    def __init__(self, nodes: list[NodeProcess], out: IO[str] = sys.stdout, env: dict[str, str] | None = None) -> None:
        self.nodes = nodes
        self._env = {} if env is None else env  # set in every node's environment
        self._out = out
        self._lock = threading.Lock()
        self.stop_requested = threading.Event()

    def say(self, name: str, line: str) -> None:
        with self._lock:
            self._out.write(f"[{name}] {line.rstrip()}\n")
            self._out.flush()

    def start(self) -> None:
        """Start every process, then the threads relaying their output (no thread runs during a fork)."""
        env = {**os.environ, **self._env, "PYTHONUNBUFFERED": "1"}
        for node in self.nodes:
            node.process = subprocess.Popen(
                node.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                env=env, start_new_session=True, preexec_fn=_die_with_parent,
            )  # fmt: skip
        for node in self.nodes:
            node.reader = threading.Thread(target=self._relay, args=(node,), daemon=True)
            node.reader.start()
            self.say("bringup", f"started {node.name} (pid {node.process.pid}): {' '.join(node.argv[3:])}")

    def _relay(self, node: NodeProcess) -> None:
        assert node.process is not None and node.process.stdout is not None
        for line in node.process.stdout:
            self.say(node.name, line)

    def first_exit(self) -> NodeProcess | None:
        """Wait until a node exits or a stop is requested; the node that exited, if any."""
        while not self.stop_requested.is_set():
            for node in self.nodes:
                if node.process is not None and node.process.poll() is not None:
                    return node
            self.stop_requested.wait(0.1)
        return None

    def stop(self, timeout: float) -> dict[str, int]:
        """SIGINT to every live node, then SIGTERM, then SIGKILL; their exit codes.

        The recorder is signalled only once the others have exited, so that it records
        everything they published, however far behind its callbacks are.
        """
        codes = {}
        others = [node for node in self.nodes if node.name != RECORDER]
        for group in (others, [node for node in self.nodes if node.name == RECORDER]):
            for node in reversed(group):
                self._signal(node, signal.SIGINT)
            for node in reversed(group):
                codes[node.name] = self._wait(node, timeout)
        for node in self.nodes:
            if node.reader is not None:
                node.reader.join(timeout=2.0)
        return codes

    @staticmethod
    def _signal(node: NodeProcess, sig: int) -> None:
        if node.process is not None and node.process.poll() is None:
            node.process.send_signal(sig)

    def _wait(self, node: NodeProcess, timeout: float) -> int:
        assert node.process is not None
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                return node.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                name = signal.Signals(sig).name
                self.say("bringup", f"{node.name} did not stop within {timeout:g} s: sending {name}")
                self._signal(node, sig)
        return node.process.wait()


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Start the stack, wait for Ctrl-C or a node's exit, stop everything."""
    try:
        nodes = plan(args, ros_args)
    except (FileNotFoundError, ValueError) as exc:
        print(f"magcath bringup: error: {exc}", file=sys.stderr)
        return 2
    stack = Stack(nodes, env=discovery_environment(args))
    previous = {
        sig: signal.signal(sig, lambda *_: stack.stop_requested.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        stack.start()
        failed = stack.first_exit()
        if failed is not None:
            stack.say("bringup", f"{failed.name} exited with code {failed.process.returncode}: stopping the others")
        else:
            stack.say("bringup", "stopping every node")
        codes = stack.stop(args.stop_timeout)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    stack.say("bringup", "exit codes: " + ", ".join(f"{name} {code}" for name, code in codes.items()))
    if args.record is not None:
        stack.say("bringup", f"recording closed: {args.record}")
    clean = (0, -signal.SIGINT)  # a node stopped by SIGINT before its handler was installed
    return 1 if failed is not None or any(code not in clean for code in codes.values()) else 0
