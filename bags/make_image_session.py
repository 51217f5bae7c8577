"""Write the sample session with MR images, ``bags/images_case_1a.mcap``, and its truth.

SYNTHETIC DATA, from the simulated scanner: the as-built catheter
(``msg_config/prototype_as_built.yaml``, N = 100; Young's modulus 12.18 MPa) under the
current steps of case 1a of Liu et al. (Section V-A: the proximal axial coil to 200 mA
in 50 mA steps, then the distal one), each imaged once in the default coronal slice
(2.19 mm pixels, 128 x 128, 5 mm; TE 5 ms, SNR 20: the imaging assumptions of
:mod:`magcath_ros.control.scanner_images`) by the renderer the scanner simulator uses.

The session is what ``magcath record`` writes of a scanner with images: per step the
delivered currents (``coil_currents``) and the field (``magnetic_field``), then 3 s into
the step (the vibrations died down, Section IV-C) the image (``mri/image``, stamped with
its acquisition) and, for evaluation only, the simulated catheter's tip
(``catheter/true_tip``); the slice plan (``mri/slice_plan``) once at the start. It has
no measured shapes: ``magcath track`` makes them from the images, and then ``magcath
fit`` calibrates the modulus against the truth in ``bags/images_case_1a_truth.yaml``.

Seeded: running this script again writes the same file.

Usage::

    python bags/make_image_session.py [--out-dir bags]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import yaml
from sensor_msgs.msg import JointState, MagneticField

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from magcath_ros.bag.mcap_io import write_messages  # noqa: E402
from magcath_ros.control.scanner_images import ImagingConfig, ScannerImages  # noqa: E402
from magcath_ros.model import DeflectionModel, load_catheter  # noqa: E402
from magcath_ros.nodes import conversions, slice_parameters  # noqa: E402
from magcath_ros.nodes.images import image_msg  # noqa: E402

NAME = "images_case_1a"
AS_BUILT = ROOT / "msg_config" / "prototype_as_built.yaml"
SEGMENTS = 100
FIELD = (-3.0, 0.0, 0.0)  # T
SEED = 20260620
START_NS = 1_700_000_000_000_000_000
STEP_S = 5.0
SCAN_S = 3.0  # s into the step: the image
#: The steps (A): case 1a's, proximal axial to 200 mA, then the distal axial.
STEPS: tuple[dict[str, float], ...] = (
    {},
    *({"proximal_axial": 0.05 * k} for k in range(1, 5)),
    *({"proximal_axial": 0.2, "distal_axial": 0.05 * k} for k in range(1, 5)),
    {"distal_axial": 0.2},
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args()
    catheter = load_catheter(AS_BUILT)
    model = DeflectionModel(catheter, SEGMENTS)
    imaging = ImagingConfig(seed=SEED)
    imager = ScannerImages(model, imaging)
    names = list(model.coil_names)
    plan = slice_parameters.plan_message(imaging.slices)
    messages: list[tuple] = [("mri/slice_plan", plan, START_NS)]
    truth_steps = []
    last = None
    for k, step in enumerate(STEPS):
        t0 = START_NS + round(k * STEP_S * 1e9)
        currents = np.array([step.get(n, 0.0) for n in names])
        solution = model.solve(currents, FIELD, initial=last)
        if not (solution.converged and solution.stable):
            raise SystemExit(f"step {k}: the as-built catheter does not solve ({solution.message})")
        last = solution
        joint = JointState(name=names, effort=[float(c) for c in currents])
        joint.header.stamp, joint.header.frame_id = conversions.time_msg(t0), "catheter_base"
        field = MagneticField()
        field.header.stamp, field.header.frame_id = conversions.time_msg(t0 + 50_000_000), "catheter_base"
        field.magnetic_field.x, field.magnetic_field.y, field.magnetic_field.z = FIELD
        t_scan = t0 + round(SCAN_S * 1e9)
        stamp = conversions.time_msg(t_scan)
        messages += [("coil_currents", joint, t0), ("magnetic_field", field, t0 + 50_000_000)]
        for frame_id, pixels in imager.images_of(solution, k).items():
            messages.append(("mri/image", image_msg(pixels, frame_id, stamp), t_scan))
        true_tip = conversions.pose_stamped(solution.tip_position, np.eye(3), "catheter_base", stamp)
        messages.append(("catheter/true_tip", true_tip, t_scan))
        truth_steps.append({"currents_mA": {n: round(1e3 * v, 3) for n, v in step.items()},
                            "true_tip_m": [round(float(v), 9) for v in solution.tip_position]})  # fmt: skip
    out = args.out_dir / f"{NAME}.mcap"
    write_messages(out, messages, flush_interval_s=None, overwrite=True)
    truth = {
        "note": f"SYNTHETIC session written by bags/make_image_session.py: the simulated scanner's images of "
        f"{AS_BUILT.relative_to(ROOT)} at N = {SEGMENTS}",
        "catheter_file": str(AS_BUILT.relative_to(ROOT)),
        "youngs_modulus": catheter.tube.youngs_modulus,
        "tip_force": list(catheter.tip_force),
        "field": list(FIELD),
        "slices": [s.to_mapping() for s in imaging.slices],
        "image_shape": list(imaging.shape),
        "echo_time": imaging.echo_time,
        "snr": imaging.snr,
        "seed": SEED,
        "steps": truth_steps,
    }
    with open(args.out_dir / f"{NAME}_truth.yaml", "w") as stream:
        yaml.safe_dump(truth, stream, sort_keys=False)
    print(f"wrote {out} ({out.stat().st_size} bytes, {len(STEPS)} steps)", file=sys.stderr)


if __name__ == "__main__":
    main()
