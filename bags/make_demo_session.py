"""Write ``bags/demo_case_1a.mcap``: the inputs of the paper's Case 1-a (Section V-A).

At 3 T (field (-3, 0, 0) T in the base frame ``catheter_base``) the proximal axial
coil is ramped 0, 50, 100, 150, 200 mA, then the distal axial coil 50, 100, 150,
200 mA with the proximal held at 200 mA: nine steps of 0.3 s. Each step has three
``coil_currents`` samples (sensor_msgs/JointState, all six coils, effort in A) and
three ``magnetic_field`` samples (sensor_msgs/MagneticField), both at 10 Hz, the
field 50 ms after the currents. Stamps and log times are the same, from a fixed
start, so the file is reproducible.

Usage::

    python bags/make_demo_session.py [-o bags/demo_case_1a.mcap]
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sensor_msgs.msg import JointState, MagneticField

from magcath_ros.bag.mcap_io import write_messages
from magcath_ros.nodes.conversions import time_msg

COILS = ("proximal_axial", "proximal_side_x", "proximal_side_y", "distal_axial", "distal_side_x", "distal_side_y")
FIELD_T = (-3.0, 0.0, 0.0)
BASE_FRAME = "catheter_base"
START_NS = 1_700_000_000_000_000_000  # 2023-11-14 22:13:20 UTC
STEP_S = 0.3
RATE_HZ = 10.0
FIELD_OFFSET_S = 0.05
LEVELS_A = (0.0, 0.05, 0.10, 0.15, 0.20)


def steps() -> list[dict[str, float]]:
    """The coil currents (A) of each step: proximal ramp, then distal ramp."""
    out = [{"proximal_axial": level, "distal_axial": 0.0} for level in LEVELS_A]
    out += [{"proximal_axial": LEVELS_A[-1], "distal_axial": level} for level in LEVELS_A[1:]]
    return out


def currents_msg(currents: dict[str, float], stamp_ns: int) -> JointState:
    msg = JointState()
    msg.header.stamp = time_msg(stamp_ns)
    msg.name = list(COILS)
    msg.effort = [float(currents.get(name, 0.0)) for name in COILS]
    return msg


def field_msg(stamp_ns: int) -> MagneticField:
    msg = MagneticField()
    msg.header.stamp = time_msg(stamp_ns)
    msg.header.frame_id = BASE_FRAME
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = FIELD_T
    return msg


def messages() -> Iterator[tuple[str, Any, int]]:
    """(topic, message, log time ns) of the whole session, in time order."""
    period_ns = int(1e9 / RATE_HZ)
    samples = round(STEP_S * RATE_HZ)
    for k, currents in enumerate(steps()):
        for i in range(samples):
            t = START_NS + int(k * STEP_S * 1e9) + i * period_ns
            yield "/coil_currents", currents_msg(currents, t), t
            t_field = t + int(FIELD_OFFSET_S * 1e9)
            yield "/magnetic_field", field_msg(t_field), t_field


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default=str(Path(__file__).with_name("demo_case_1a.mcap")))
    args = parser.parse_args()
    paths = write_messages(args.output, messages(), overwrite=True)
    print(f"wrote {', '.join(str(p) for p in paths)}: {len(steps())} steps, {2 * len(steps()) * 3} messages")


if __name__ == "__main__":
    main()
