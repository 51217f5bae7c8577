"""An MR image of a recorded session with the tracked and the true tip drawn over it.

``magcath demo --closed-loop --images`` draws the last image of the closed loop this way:
the image in its slice's pixel grid (rows down, columns across; axes in mm along the
slice's row and column directions from its origin), the tracked tip
(``catheter/measured_tip``) and the simulator's true tip (``catheter/true_tip``) of the
same stamp projected into the slice, and their distance in the title.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from magcath_ros.bag.mcap_io import SessionReader, deserialize
from magcath_ros.nodes import conversions, slice_parameters
from magcath_ros.nodes.images import image_array

IMAGE, PLAN, TRACKED, TRUE = "/mri/image", "/mri/slice_plan", "/catheter/measured_tip", "/catheter/true_tip"


def last_tracked_image(recording: Path, start_ns: int = 0) -> tuple | None:
    """(slice, pixels, tracked tip, true tip) of the last image from ``start_ns`` on whose
    stamp has a tracked and a true tip; ``None`` if there is none."""
    reader = SessionReader(recording)
    plan, images, tips = {}, {}, {TRACKED: {}, TRUE: {}}
    for raw in reader.messages([t for t in (IMAGE, PLAN, TRACKED, TRUE) if t in reader.topics]):
        msg = deserialize(raw)
        if raw.topic == PLAN:
            plan.update({s.frame_id: s for s in slice_parameters.plan_from_text(msg.data)})
            continue
        stamp = conversions.stamp_ns(msg.header.stamp)
        if stamp < start_ns:
            continue
        if raw.topic == IMAGE:
            images[stamp] = msg
        else:
            tips[raw.topic][stamp] = conversions.pose_arrays(msg)[0][0]
    for stamp in sorted(images, reverse=True):
        msg = images[stamp]
        if stamp in tips[TRACKED] and stamp in tips[TRUE] and msg.header.frame_id in plan:
            return plan[msg.header.frame_id], image_array(msg), tips[TRACKED][stamp], tips[TRUE][stamp]
    return None


def draw(recording: Path, picture: Path, start_ns: int = 0) -> bool:
    """Draw :func:`last_tracked_image` to ``picture``; whether there was one to draw."""
    found = last_tracked_image(recording, start_ns)
    if found is None:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    slice_, pixels, tracked, true = found
    rows, columns = pixels.shape
    dr, dc = (1e3 * v for v in slice_.pixel_spacing)
    fig, ax = plt.subplots(figsize=(5.2, 5.2), dpi=120)
    extent = (-0.5 * dc, (columns - 0.5) * dc, (rows - 0.5) * dr, -0.5 * dr)
    ax.imshow(pixels, cmap="gray", extent=extent, interpolation="nearest")
    for tip, style, label in ((true, "o", "true tip"), (tracked, "+", "tracked tip")):
        r, c, distance = slice_.base_to_pixel(tip)
        ax.plot(float(c) * dc, float(r) * dr, style, ms=12, mfc="none", mew=1.6,
                label=f"{label} ({1e3 * float(distance):+.1f} mm off the plane)")  # fmt: skip
    error = 1e3 * np.linalg.norm(np.asarray(tracked) - np.asarray(true))
    ax.set_title(f"slice {slice_.frame_id!r}: tracked tip {error:.2f} mm from the true tip", fontsize=9)
    ax.set_xlabel("along the columns (mm)")
    ax.set_ylabel("along the rows (mm)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    picture.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(picture)
    plt.close(fig)
    return True
