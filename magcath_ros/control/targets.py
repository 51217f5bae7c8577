"""Target lists: tip targets with dwell times, as ``magcath targets FILE.yaml`` plays them.

The file (SI units, base frame)::

    frame: catheter_base        # optional: the frame of every position (default catheter_base)
    targets:
      - position: [-0.03, 0.0, 0.15]   # m
        dwell: 3.0                     # s to hold this target before the next one (0: go on at once)
      - position: [0.02, 0.005, 0.152]
        dwell: 3.0
        direction: [0.0, 0.0, 1.0]     # optional: the tip axis, any length but zero

Every problem is a ``ValueError`` naming the file and the field. No ROS.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from magcath_ros.model.catheter import read_yaml_file

DEFAULT_FRAME = "catheter_base"


@dataclass(frozen=True)
class TargetStep:
    """One target: ``position`` (m, 3), ``dwell`` (s), optional unit ``direction`` of the tip axis."""

    position: np.ndarray
    dwell: float
    direction: np.ndarray | None = None


@dataclass(frozen=True)
class TargetList:
    """A played list of targets, all in ``frame``."""

    frame: str
    steps: tuple[TargetStep, ...]

    @property
    def duration(self) -> float:
        """s: the sum of the dwell times."""
        return float(sum(step.dwell for step in self.steps))


def _vector(where: str, value: Any) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ValueError(f"{where}: expected a list of 3 numbers, got {value!r}")
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise ValueError(f"{where}: expected numbers, got {value!r}")
    v = np.array(value, dtype=float)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: must be finite, got {value!r}")
    return v


def targets_from_dict(data: Any, source: str = "<memory>") -> TargetList:
    """Validate a parsed target file (see the module docstring)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{source}: expected a mapping with a 'targets' list, got {type(data).__name__}")
    unknown = set(data) - {"frame", "targets"}
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {sorted(unknown)}; allowed: ['frame', 'targets']")
    frame = data.get("frame", DEFAULT_FRAME)
    if not isinstance(frame, str) or not frame.strip():
        raise ValueError(f"{source}: frame: expected a non-empty string, got {frame!r}")
    items = data.get("targets")
    if not isinstance(items, list) or not items:
        raise ValueError(f"{source}: targets: expected a non-empty list of targets, got {items!r}")
    steps = []
    for i, item in enumerate(items):
        where = f"{source}: targets[{i}]"
        if not isinstance(item, Mapping):
            raise ValueError(f"{where}: expected a mapping with position and dwell, got {item!r}")
        unknown = set(item) - {"position", "dwell", "direction"}
        missing = {"position", "dwell"} - set(item)
        if unknown or missing:
            what = f"unknown key(s) {sorted(unknown)}" if unknown else f"missing key(s) {sorted(missing)}"
            raise ValueError(f"{where}: {what}; keys: position (m), dwell (s), direction (optional)")
        position = _vector(f"{where}.position", item["position"])
        dwell = item["dwell"]
        if isinstance(dwell, bool) or not isinstance(dwell, (int, float)) or not (math.isfinite(dwell) and dwell >= 0):
            raise ValueError(f"{where}.dwell: expected a number of seconds >= 0, got {dwell!r}")
        direction = None
        if item.get("direction") is not None:
            direction = _vector(f"{where}.direction", item["direction"])
            norm = float(np.linalg.norm(direction))
            if norm < 1e-12:
                raise ValueError(f"{where}.direction: must not be the zero vector")
            direction = direction / norm
        steps.append(TargetStep(position=position, dwell=float(dwell), direction=direction))
    return TargetList(frame=frame, steps=tuple(steps))


def load_targets(path: str | Path) -> TargetList:
    """Read and validate a target file."""
    return targets_from_dict(read_yaml_file(path, "the target list"), source=str(path))
