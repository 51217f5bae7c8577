"""MR images grouped into acquisitions, each with the currents delivered when it was taken.

A scanner sends one image per slice of its plan for each acquisition, all with the
acquisition's time (their stamp). :class:`Acquisitions` collects them: an acquisition is
complete once every planned slice has arrived, or (a slice lost) once an image of a
later acquisition arrives. It also keeps the delivered currents by their stamps, so
that each acquisition is tracked with the currents last delivered at or before its
time. Used alike by the tracker node (live) and ``magcath track`` (a recorded session).
Times are integer ns; currents in A, in the model's coil order. No ROS.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

CURRENTS_KEPT = 256  # delivered-currents updates kept to find those at an acquisition's time


@dataclass(frozen=True)
class Acquisition:
    """The images of one acquisition (slice frame_id -> pixels) and the delivered currents (A)."""

    stamp_ns: int
    images: dict[str, np.ndarray]
    currents: np.ndarray


class Acquisitions:
    """Images into acquisitions (module docstring). ``add_image`` raises ``ValueError``
    for a slice not in the plan or an image older than the last acquisition completed."""

    def __init__(self, coil_count: int, frame_ids: Iterable[str]) -> None:
        self.frame_ids = set(frame_ids)
        self._zero = np.zeros(coil_count)
        self._currents: deque[tuple[int, np.ndarray]] = deque(maxlen=CURRENTS_KEPT)
        self._pending: dict[int, dict[str, np.ndarray]] = {}
        self.last_stamp_ns = -1

    def add_currents(self, stamp_ns: int, currents: np.ndarray) -> None:
        """The currents (A, every coil) delivered from ``stamp_ns`` on."""
        self._currents.append((int(stamp_ns), np.asarray(currents, dtype=float).copy()))

    def deliver(self, stamp_ns: int, update: Mapping[int, float]) -> None:
        """Some coils' currents (A, by index in the model's coil order) delivered from
        ``stamp_ns`` on; the other coils keep those of the last update (zero before any)."""
        currents = (self._currents[-1][1] if self._currents else self._zero).copy()
        for index, current in update.items():
            currents[index] = current
        self.add_currents(stamp_ns, currents)

    def currents_at(self, stamp_ns: int) -> np.ndarray:
        """The currents last delivered at or before ``stamp_ns`` (zero before any)."""
        earlier = [currents for t, currents in self._currents if t <= stamp_ns]
        return (earlier[-1] if earlier else self._zero).copy()

    def add_image(self, frame_id: str, stamp_ns: int, pixels: np.ndarray) -> list[Acquisition]:
        """Add one image; the acquisitions it completes, oldest first."""
        if frame_id not in self.frame_ids:
            raise ValueError(f"frame_id {frame_id!r} is no slice of the plan {sorted(self.frame_ids)}")
        if stamp_ns <= self.last_stamp_ns:
            raise ValueError(f"stamped {stamp_ns} ns, not after the last acquisition ({self.last_stamp_ns} ns)")
        self._pending.setdefault(stamp_ns, {})[frame_id] = pixels
        done = [self._complete(s) for s in sorted(self._pending) if s < stamp_ns]  # a later one began
        if set(self._pending[stamp_ns]) >= self.frame_ids:
            done.append(self._complete(stamp_ns))
        return done

    def flush(self) -> list[Acquisition]:
        """The acquisitions still incomplete (the end of a session), oldest first."""
        return [self._complete(s) for s in sorted(self._pending)]

    def _complete(self, stamp_ns: int) -> Acquisition:
        self.last_stamp_ns = max(self.last_stamp_ns, stamp_ns)
        return Acquisition(stamp_ns, self._pending.pop(stamp_ns), self.currents_at(stamp_ns))
