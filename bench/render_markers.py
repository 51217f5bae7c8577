"""Draw the catheter markers of a recorded session with matplotlib (no RViz or Foxglove needed).

Reads ``/catheter/markers`` (visualization_msgs/MarkerArray) from an MCAP file with the
independent ``rosbags`` reader, applies the messages in order as a viewer does (ADD
replaces the element of the same ns/id, DELETE removes it, DELETEALL clears the topic),
and draws the scene at a few moments as orthographic x-z views (the MR image plane),
in millimetres: CYLINDERs as their silhouettes, SPHERE_LISTs as discs, ARROWs,
LINE_STRIPs and TEXT.

Usage (from the repository root; the recording is what ``magcath record`` writes while
``magcath demo`` runs, see the README)::

    .venv/bin/python bench/render_markers.py out/watched.mcap -o bench/results/markers_demo.png [--panels 3]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, FancyArrow, Polygon
from rosbags.highlevel import AnyReader

TOPIC = "/catheter/markers"
ARROW, CYLINDER, SPHERE, LINE_STRIP, SPHERE_LIST, TEXT = 0, 3, 2, 4, 7, 9
ADD, DELETE, DELETEALL = 0, 2, 3
PLANE = (0, 2)  # x, z


def read_scenes(path: Path) -> list[tuple[int, dict[tuple[str, int], Any]]]:
    """(log time ns, the scene after that message) for every MarkerArray on :data:`TOPIC`."""
    scenes = []
    scene: dict[tuple[str, int], Any] = {}
    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == TOPIC]
        if not connections:
            raise SystemExit(f"{path}: no {TOPIC} topic")
        for connection, log_time, raw in reader.messages(connections):
            for marker in reader.deserialize(raw, connection.msgtype).markers:
                key = (marker.ns, marker.id)
                if marker.action == DELETEALL:
                    scene = {k: m for k, m in scene.items() if marker.ns and k[0] != marker.ns}
                elif marker.action == DELETE:
                    scene.pop(key, None)
                elif marker.action == ADD:
                    scene[key] = marker
            scenes.append((log_time, dict(scene)))
    return scenes


def _rotation(q: Any) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _mm(point: Any) -> np.ndarray:
    return 1e3 * np.array([point.x, point.y, point.z])[list(PLANE)]


def _colour(marker: Any) -> tuple[float, float, float, float]:
    c = marker.color
    return (c.r, c.g, c.b, c.a)


def draw(ax: Any, scene: dict[tuple[str, int], Any], texts: bool = True) -> None:
    """Every marker of ``scene`` in the x-z plane (mm); TEXT centred on its position, as viewers do."""
    for marker in sorted(scene.values(), key=lambda m: {CYLINDER: 1, SPHERE_LIST: 0}.get(m.type, 2)):
        colour = _colour(marker)
        edge = (0.2, 0.2, 0.2, 0.6)
        if marker.type == CYLINDER:
            axis = _rotation(marker.pose.orientation)[:, 2][list(PLANE)]
            centre = _mm(marker.pose.position)
            half = 0.5e3 * marker.scale.z * axis
            norm = np.hypot(*axis)
            side = 0.5e3 * marker.scale.x * (np.array([-axis[1], axis[0]]) / norm if norm > 1e-9 else np.array([1, 0]))
            corners = [centre - half - side, centre + half - side, centre + half + side, centre - half + side]
            ax.add_patch(Polygon(corners, closed=True, facecolor=colour, edgecolor=edge, lw=0.3, zorder=2))
        elif marker.type in (SPHERE_LIST, SPHERE):
            points = marker.points if marker.type == SPHERE_LIST else [marker.pose.position]
            for p in points:
                ax.add_patch(Circle(_mm(p), 0.5e3 * marker.scale.x, facecolor=colour, lw=0, zorder=1))
        elif marker.type == ARROW and len(marker.points) == 2:
            start, end = _mm(marker.points[0]), _mm(marker.points[1])
            d = end - start
            ax.add_patch(FancyArrow(*start, *d, width=1e3 * marker.scale.x, head_width=1e3 * marker.scale.y,
                                    head_length=min(1e3 * marker.scale.z, np.hypot(*d)), length_includes_head=True,
                                    color=colour, zorder=3))  # fmt: skip
        elif marker.type == LINE_STRIP:
            xy = np.array([_mm(p) for p in marker.points])
            ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.0, zorder=3)
        elif marker.type == TEXT and texts:
            ax.text(*_mm(marker.pose.position), marker.text, fontsize=5.5, ha="center", va="center", zorder=4)


def bounds(scenes: list[dict[tuple[str, int], Any]]) -> np.ndarray:
    """(min, max) of the x-z coordinates (mm) of every position and point in ``scenes``."""
    xy = [_mm(m.pose.position) for s in scenes for m in s.values()]
    xy += [_mm(p) for s in scenes for m in s.values() for p in m.points]
    return np.array([np.min(xy, axis=0), np.max(xy, axis=0)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", type=Path, help="an MCAP file with /catheter/markers")
    parser.add_argument("-o", "--output", type=Path, default=Path("out/markers.png"))
    parser.add_argument("--panels", type=int, default=3, help="moments drawn, evenly spread over the recording")
    args = parser.parse_args()

    scenes = [(t, s) for t, s in read_scenes(args.session) if s]
    if not scenes:
        raise SystemExit(f"{args.session}: {TOPIC} holds no markers to draw")
    picks = np.unique(np.linspace(0, len(scenes) - 1, max(args.panels, 1)).round().astype(int))
    fig, axes = plt.subplots(1, len(picks) + 1, figsize=(3.2 * (len(picks) + 1), 4.4), dpi=120, squeeze=False)
    t0 = scenes[0][0]
    (x0, z0), (x1, z1) = bounds([scenes[i][1] for i in picks])
    for ax, index in zip(axes[0][:-1], picks, strict=True):
        log_time, scene = scenes[index]
        draw(ax, scene)
        ax.set_title(f"t = {(log_time - t0) / 1e9:.2f} s", fontsize=9)
        ax.set_xlim(x0 - 10, x1 + 40)
        ax.set_ylim(z1 + 10, z0 - 15)  # z down: the catheter hangs from the clamp
    # The last moment again, close up on the tip: tube diameter, distal coil set, tip frame.
    zoom = axes[0][-1]
    draw(zoom, scenes[picks[-1]][1], texts=False)
    tip = _mm(scenes[picks[-1]][1][("tip_frame", 0)].points[0])
    zoom.set_xlim(tip[0] - 14, tip[0] + 14)
    zoom.set_ylim(tip[1] + 14, tip[1] - 14)
    zoom.set_title("close-up of the tip", fontsize=9)
    for ax in axes[0]:
        ax.set_xlabel("x (mm)")
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3)
    axes[0][0].set_ylabel("z (mm)")
    fig.suptitle(f"{args.session.name}: /catheter/markers drawn with matplotlib (x-z projection)", fontsize=9)
    fig.tight_layout()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output)
    print(f"wrote {args.output} ({len(picks)} moments of {len(scenes)} marker messages)")


if __name__ == "__main__":
    main()
