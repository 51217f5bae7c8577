"""The bridges' latency and cost: ``PYTHONPATH=. python bench/bridges.py`` -> ``bench/results/bridges.md``.

One process: the model node (N=27), the OpenIGTLink bridge and the Foxglove bridge on one
executor in a thread; a probe publishes JointStates from the main thread, each a new
current (so each is solved), stamped with its index; the peers are the ones no one here
wrote: pyigtl's ``OpenIGTLinkClient`` and a ``websockets`` client subscribed to
``/catheter/tip``. Latency: from ``publish`` of a JointState to the arrival, at the peer,
of the message stamped with it (a CatheterTip TRANSFORM, or a Foxglove message data frame
of catheter/tip, whose CDR stamp is read). It includes the model's solve. pyigtl keeps
only the newest message per device, so its arrivals are timed by a dict that notes each
message as pyigtl stores it; nothing of pyigtl is changed.

The image cost: a 256 x 256 float32 IMAGE ``MRImage`` sent by the pyigtl client until
``mri/image`` arrives at a probe (end to end, the pack and the TCP included), and the
bridge's own work per image (conversion to sensor_msgs/Image, slice mapping, publish), timed
on the same messages taken off the wire.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyigtl
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, JointState, MagneticField
from websockets.sync.client import connect

from magcath_ros.nodes import conversions
from magcath_ros.nodes.foxglove_bridge import FoxgloveBridge
from magcath_ros.nodes.igtl_bridge import IgtlBridgeNode
from magcath_ros.nodes.model_node import ModelNode

RESULTS = Path(__file__).resolve().parent / "results" / "bridges.md"
BASE_S = 1_000_000  # s: the inputs' stamps are BASE_S + index ms


class Arrivals(dict):
    """pyigtl's per-device store of incoming messages, noting each arrival (time, message)."""

    def __init__(self) -> None:
        super().__init__()
        self.log: list[tuple[float, Any]] = []

    def __setitem__(self, key: str, value: Any) -> None:
        self.log.append((time.perf_counter(), value))
        super().__setitem__(key, value)


def _index(stamp_s: float) -> int:
    return round((stamp_s - BASE_S) * 1000.0)


def wait(predicate: Callable[[], bool], timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


class Rig:
    def __init__(self, context: Any) -> None:
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        port0 = [Parameter("port", value=0)]
        self.model = ModelNode(context=context)
        self.igtl = IgtlBridgeNode(context=context, parameter_overrides=port0)
        self.fox = FoxgloveBridge(
            context=context, parameter_overrides=[*port0, Parameter("topics", value=["catheter/tip"])]
        )
        self.probe = Node("bench_probe", context=context)
        self.images: list[tuple[float, Image]] = []
        self.probe.create_subscription(Image, "mri/image", lambda m: self.images.append((time.perf_counter(), m)), 100)
        self.tips: dict[int, float] = {}  # input index -> arrival of its tip at the ROS probe
        self.probe.create_subscription(PoseStamped, "catheter/tip", self._on_tip, 1000)
        for node in (self.model, self.igtl, self.fox, self.probe):
            self.executor.add_node(node)
        self.spinning = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.sender = Node("bench_sender", context=context)  # publishes from the main thread
        self.currents = self.sender.create_publisher(JointState, "coil_currents", 1000)
        self.field = self.sender.create_publisher(MagneticField, "magnetic_field", 10)

    def _on_tip(self, msg: PoseStamped) -> None:
        self.tips.setdefault(_index(conversions.stamp_ns(msg.header.stamp) / 1e9), time.perf_counter())

    def _spin(self) -> None:
        while self.spinning and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.spinning = False
        self.thread.join(timeout=5.0)
        for node in (self.model, self.igtl, self.fox, self.probe, self.sender):
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)


class FoxgloveWatcher:
    """A websockets client subscribed to /catheter/tip, noting each message's arrival and CDR stamp."""

    def __init__(self, port: int) -> None:
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10).__enter__()
        self.log: list[tuple[float, int]] = []
        self.channel: int | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            try:
                frame = self.ws.recv()
            except Exception:  # closed: the bench is over
                return
            now = time.perf_counter()
            if isinstance(frame, str):
                message = json.loads(frame)
                for channel in message.get("channels", []) if message["op"] == "advertise" else []:
                    if channel["topic"] == "/catheter/tip" and self.channel is None:
                        self.channel = channel["id"]
                        subscription = {"id": 1, "channelId": channel["id"]}
                        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscription]}))
            elif frame[0] == 1:
                sec, nanosec = struct.unpack_from("<iI", frame, 13 + 4)  # after the opcode header and CDR's own
                self.log.append((now, _index(sec + nanosec * 1e-9)))

    def close(self) -> None:
        self.ws.close()


def _stats(latencies_ms: list[float]) -> tuple[str, str]:
    if not latencies_ms:
        return "-", "-"
    return f"{np.median(latencies_ms):.2f}", f"{np.percentile(latencies_ms, 99):.2f}"


def run_rate(rig: Rig, client: pyigtl.OpenIGTLinkClient, arrivals: Arrivals, fox: FoxgloveWatcher,
             rate: float, count: int, first: int) -> dict[str, Any]:  # fmt: skip
    sent: dict[int, float] = {}
    igtl_before, fox_before = len(arrivals.log), len(fox.log)
    period = 1.0 / rate
    start = time.perf_counter()
    for k in range(first, first + count):
        due = start + (k - first) * period
        while time.perf_counter() < due:
            time.sleep(min(0.001, max(0.0, due - time.perf_counter())))
        msg = JointState(name=["distal_axial", "proximal_axial"], effort=[0.02 + 1e-4 * (k % 1000), 0.03])
        msg.header.stamp = conversions.time_msg(BASE_S * 10**9 + k * 10**6)
        sent[k] = time.perf_counter()
        rig.currents.publish(msg)

    def transforms() -> int:
        return sum(1 for _, m in arrivals.log[igtl_before:] if m.device_name == "CatheterTip")

    def answered() -> int:
        return sum(1 for k in sent if k in rig.tips)

    wait(lambda: answered() >= count and len(fox.log) - fox_before >= count and transforms() >= count, 5.0)
    igtl = {_index(m.timestamp): t for t, m in arrivals.log[igtl_before:] if m.device_name == "CatheterTip"}
    foxes = {k: t for t, k in fox.log[fox_before:]}
    igtl_ms = [(igtl[k] - sent[k]) * 1e3 for k in sent if k in igtl]
    fox_ms = [(foxes[k] - sent[k]) * 1e3 for k in sent if k in foxes]
    ros_ms = [(rig.tips[k] - sent[k]) * 1e3 for k in sent if k in rig.tips]
    return {"rate": rate, "inputs": count, "tips": len(ros_ms), "igtl": len(igtl_ms), "fox": len(fox_ms),
            "ros_ms": _stats(ros_ms), "igtl_ms": _stats(igtl_ms), "fox_ms": _stats(fox_ms)}  # fmt: skip


def image_cost(rig: Rig, client: pyigtl.OpenIGTLinkClient, count: int) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    ijk = np.eye(4)
    ijk[:3, 0], ijk[:3, 1], ijk[:3, 2] = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -5.0, 0.0]
    ijk[:3, 3] = [-128.0, 0.0, 0.0]
    end_to_end, own = [], []
    for k in range(count):
        voxels = rng.random((1, 256, 256), dtype=np.float32)
        message = pyigtl.ImageMessage(voxels, ijk_to_world_matrix=ijk, world_coordinate_system="ras",
                                      device_name="MRImage", timestamp=BASE_S + k)  # fmt: skip
        before = len(rig.images)
        start = time.perf_counter()
        client.send_message(message, wait=False)
        wait(lambda before=before: len(rig.images) > before, 10.0)
        end_to_end.append((rig.images[-1][0] - start) * 1e3)
        time.sleep(0.05)
    # The bridge's own work, on an image as it comes off the wire (unpacked by pyigtl).
    wire = pyigtl.ImageMessage()
    data = pyigtl.ImageMessage(rng.random((1, 256, 256), dtype=np.float32), ijk_to_world_matrix=ijk,
                               world_coordinate_system="ras", device_name="MRImage").pack()  # fmt: skip
    wire.unpack(pyigtl.MessageBase.parse_header(data[:58]), data[58:])
    for _ in range(count):
        start = time.perf_counter()
        rig.igtl._on_image(wire)
        own.append((time.perf_counter() - start) * 1e3)
    return {"count": count, "end_to_end": _stats(end_to_end), "own": _stats(own),
            "bytes": len(data)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="s of inputs at each rate (default 10)")
    parser.add_argument("--images", type=int, default=30, help="images for the image cost (default 30)")
    args = parser.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    load_start = os.getloadavg()
    context = rclpy.Context()
    rclpy.init(context=context)
    rig = Rig(context)
    client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=rig.igtl.endpoint.port)
    arrivals = Arrivals()
    with client.lock_incoming_messages:
        client.incoming_messages = arrivals
    fox = FoxgloveWatcher(rig.fox.server.port)
    try:
        assert wait(lambda: rig.igtl.endpoint.peer_count == 1 and rig.currents.get_subscription_count() > 0)
        field = MagneticField()
        field.header.frame_id = "catheter_base"
        field.magnetic_field.x = -3.0
        rig.field.publish(field)
        assert wait(lambda: fox.channel is not None), "no Foxglove channel"
        for k in range(100):  # until the subscription is live end to end
            rig.currents.publish(JointState(name=["distal_axial"], effort=[0.01 + 1e-4 * k]))
            if wait(lambda: len(fox.log) > 0, 0.2):
                break
        assert fox.log, "no Foxglove message"
        rows = []
        first = 0
        for rate in (10.0, 100.0):
            count = round(rate * args.seconds)
            rows.append(run_rate(rig, client, arrivals, fox, rate, count, first))
            first += count
        images = image_cost(rig, client, args.images)
    finally:
        fox.close()
        client.stop()
        rig.close()
        rclpy.shutdown(context=context)
    load_end = os.getloadavg()
    write(rows, images, load_start, load_end)
    print(RESULTS.read_text())


def write(rows: list[dict[str, Any]], images: dict[str, Any], load_start: tuple, load_end: tuple) -> None:
    def load(values: tuple) -> str:
        return ", ".join(f"{v:.1f}" for v in values)

    lines = [
        "# The bridges: latency and image cost",
        "",
        "`PYTHONPATH=. python bench/bridges.py`, one process (model node N=27, both bridges and the peers), "
        f"on 2 cores shared with other work: load average {load(load_start)} at the start, "
        f"{load(load_end)} at the end.",
        "",
        "## Latency",
        "",
        "From a JointState published (each a new current, so each is solved) to the tip stamped with it: at a "
        "ROS subscriber in the same process (the model's share), as a CatheterTip TRANSFORM at pyigtl's "
        "OpenIGTLinkClient, as a catheter/tip message at a websockets Foxglove client. Inputs that arrive while "
        "the model solves are coalesced by the model node (the newest wins): *tips published* counts the inputs "
        "that got a tip, which the bridges had to forward; *received* what arrived at each peer.",
        "",
        "| input rate (Hz) | inputs | tips published | ROS median / p99 (ms) | TRANSFORMs received "
        "| IGTL median / p99 (ms) | Foxglove messages received | Foxglove median / p99 (ms) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['rate']:g} | {r['inputs']} | {r['tips']} | {' / '.join(r['ros_ms'])} | {r['igtl']} "
                     f"| {' / '.join(r['igtl_ms'])} | {r['fox']} | {' / '.join(r['fox_ms'])} |")  # fmt: skip
    lines += [
        "",
        "## Image cost",
        "",
        f"A 256 x 256 float32 IMAGE ({images['bytes']} bytes on the wire) into mri/image, {images['count']} images:",
        "",
        "| measure | median (ms) | p99 (ms) |",
        "|---|---:|---:|",
        f"| pyigtl send -> mri/image at a probe (end to end) | {' | '.join(images['end_to_end'])} |",
        f"| the bridge's own work (sensor_msgs/Image, slice mapping, publish) | {' | '.join(images['own'])} |",
        "",
        "pyigtl's client sends from a thread that waits up to 10 ms on its socket between two turns: that "
        "polling is part of the end-to-end figure.",
        "",
    ]
    RESULTS.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
