"""The command shaped at the catheter's modes at its destination.

The catheter in water swings after a change of current; its first bending modes depend on
its shape (the field's magnetic stiffness and the weight's tension change with it). So for
each new destination (a target's full inverse) the shaper is designed at the modes of the
dynamic model linearised at that destination's equilibrium
(:meth:`magcath_ros.model.dynamics.CatheterDynamics.modes`), not at one fixed frequency.
Modes whose frequencies lie within ``MERGE_RATIO`` of one another (the two bending planes of
a nearly straight catheter) are shaped as one, at their geometric mean: a ZVD shaper leaves
under 2 % of a mode 7 % off its design (:mod:`.shaping`), and one shaper is half the delay
of two convolved. Corrections (small moves about the same destination) keep the design.

When the modes cannot be had (the linearisation failed) the last design stays, and
``message`` says why. :meth:`prepare` loads the linearisation's kernels for a new field
before the first destination needs them. No ROS; SI units.
"""

from __future__ import annotations

import contextlib
from typing import Protocol

import numpy as np

from magcath_ros.control.shaping import UNSHAPED, ShapedCommand, Shaper, ShaperKind, design

#: Modes closer than this frequency ratio are shaped as one (module docstring).
MERGE_RATIO = 1.15


class Modes(Protocol):
    """What :meth:`ModeSource.modes` returns (the dynamic model's ``Modes``)."""

    frequencies: np.ndarray  # Hz
    damping_ratios: np.ndarray  # 1


class ModeSource(Protocol):
    """The dynamic model's linearisation (:class:`magcath_ros.model.dynamics.CatheterDynamics`)."""

    def modes(self, currents: np.ndarray, field: np.ndarray, count: int = 2, shapes: bool = True) -> Modes: ...


def merged(frequencies: np.ndarray, dampings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The modes to shape: runs of modes within ``MERGE_RATIO`` of the lowest of the run become one,
    at the run's geometric mean frequency and mean damping ratio (ascending frequency)."""
    order = np.argsort(frequencies)
    f, z = np.asarray(frequencies, dtype=float)[order], np.asarray(dampings, dtype=float)[order]
    out_f, out_z, start = [], [], 0
    for k in range(1, len(f) + 1):
        if k == len(f) or f[k] > MERGE_RATIO * f[start]:
            out_f.append(float(np.exp(np.mean(np.log(f[start:k])))))
            out_z.append(float(np.mean(z[start:k])))
            start = k
    return np.array(out_f), np.array(out_z)


class ModalShaper:
    """The shaped command (A) and its design at the destination's modes (module docstring)."""

    def __init__(
        self, kind: ShaperKind, source: ModeSource, size: int, count: int, limits: np.ndarray | None = None
    ) -> None:
        self.kind = kind
        self.source = source
        self.count = int(count)
        self.size = int(size)  # coils
        self.command = ShapedCommand(size, limits=limits)  # limits: A per coil
        self.frequencies = np.zeros(0)  # Hz: the modes shaped
        self.dampings = np.zeros(0)
        self.message = "no design yet: unshaped"

    @property
    def shaper(self) -> Shaper:
        return self.command.shaper

    def prepare(self, field: np.ndarray) -> None:
        """Load the linearisation's compiled kernels now, with the modes at rest in ``field`` (T),
        so that the first destination does not wait for them; the design does not change."""
        with contextlib.suppress(ValueError, RuntimeError, np.linalg.LinAlgError):  # a destination says why
            self.source.modes(np.zeros(self.size), field, self.count, shapes=False)

    def design_at(self, currents: np.ndarray, field: np.ndarray) -> None:
        """Design the shaper at the modes of the equilibrium of ``currents`` (A) in ``field`` (T)."""
        try:
            modes = self.source.modes(currents, field, self.count, shapes=False)  # the shaper needs no shapes
            frequencies = np.asarray(modes.frequencies, dtype=float)
            dampings = np.asarray(modes.damping_ratios, dtype=float)
            if len(frequencies) == 0 or not (np.all(np.isfinite(frequencies)) and np.all(frequencies > 0.0)):
                raise ValueError(f"no usable mode (frequencies {frequencies.tolist()} Hz)")
            if not np.all(np.isfinite(dampings)):
                raise ValueError(f"damping ratios {dampings.tolist()} are not finite")
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
            self.message = f"the modes at the destination failed ({exc}): the last design stays"
            return
        self.frequencies, self.dampings = merged(frequencies, dampings)
        self.command.shaper = design(self.kind, self.frequencies, self.dampings)
        pairs = zip(self.frequencies, self.dampings, strict=True)
        described = ", ".join(f"{f:.3f} Hz (zeta {z:.3f})" for f, z in pairs)
        self.message = (
            f"{self.kind.value} at {described}, {self.shaper.duration:.3f} s"
            if self.shaper is not UNSHAPED
            else f"unshaped: no mode rings ({described})"
        )

    def update(self, t: float, command: np.ndarray, shaped: bool = True) -> np.ndarray:
        """The shaped command at ``t`` (s) for the rate-limited ``command`` (A); a change made with
        ``shaped`` False goes out unshaped (the earlier changes keep their parts)."""
        if shaped:
            return self.command.update(t, command)
        designed, self.command.shaper = self.command.shaper, UNSHAPED
        try:
            return self.command.update(t, command)
        finally:
            self.command.shaper = designed

    @property
    def busy(self) -> bool:
        return self.command.busy
