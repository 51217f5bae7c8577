"""MR images grouped into acquisitions, each with the currents delivered and the slice plan in force when it was taken.

A scanner sends one image per slice of its plan for each acquisition, all with the
acquisition's time (their stamp). :class:`Acquisitions` collects them: an acquisition is
complete once every slice planned at its time has arrived, or (a slice lost) once an
image of a later acquisition arrives. It also keeps the delivered currents by their
stamps, so that each acquisition is tracked with the currents last delivered at or
before its time, and the slice plans by the time they apply from: a plan moved during
a procedure (:mod:`.slice_follower`) is announced before its first images, and the
images taken before it, which may still be on their way, keep the plan they were taken
in. Used alike by the tracker node (live) and ``magcath track`` (a recorded session).
Times are integer ns; currents in A, in the model's coil order. No ROS.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from magcath_ros.imaging.slices import Slice

CURRENTS_KEPT = 256  # delivered-currents updates kept to find those at an acquisition's time


@dataclass(frozen=True)
class Acquisition:
    """The images of one acquisition (slice frame_id -> pixels), the delivered currents (A)
    and the plan it was taken in (frame_id -> slice: every slice known at its time)."""

    stamp_ns: int
    images: dict[str, np.ndarray]
    currents: np.ndarray
    slices: dict[str, Slice]


class Acquisitions:
    """Images into acquisitions (module docstring), starting with the plan ``slices``.
    ``add_image`` raises ``ValueError`` for a slice in no plan or an image older than the
    last acquisition completed."""

    def __init__(self, coil_count: int, slices: Iterable[Slice]) -> None:
        self._slices = {s.frame_id: s for s in slices}
        self._plans: list[tuple[int, dict[str, Slice]]] = []  # (from ns, slices) not yet in force, in order
        self._zero = np.zeros(coil_count)
        self._currents: deque[tuple[int, np.ndarray]] = deque(maxlen=CURRENTS_KEPT)
        self._pending: dict[int, dict[str, np.ndarray]] = {}
        self.last_stamp_ns = -1

    @property
    def frame_ids(self) -> set[str]:
        """The slices an image may be of: those of the plan in force and of the plans announced."""
        return set(self._slices).union(*(plan for _, plan in self._plans))

    @property
    def latest_plan(self) -> dict[str, Slice]:
        """The plan (frame_id -> slice) of the acquisitions after the last plan announced."""
        return self.plan_at(self._plans[-1][0] if self._plans else self.last_stamp_ns + 1)

    def add_plan(self, slices: Iterable[Slice], from_ns: int | None = None) -> None:
        """``slices`` (each replacing the slice of its frame_id, or joining the plan) in force
        for the acquisitions stamped at or after ``from_ns``; ``None``: for every
        acquisition not completed yet (so also a plan that comes after its first acquisition
        was completed). A plan may not start before one announced earlier and still to come."""
        start = max(self.last_stamp_ns + 1, -1 if from_ns is None else int(from_ns))
        if self._plans and start < self._plans[-1][0]:
            raise ValueError(f"a plan from {start} ns starts before the one announced from {self._plans[-1][0]} ns")
        self._plans.append((start, {s.frame_id: s for s in slices}))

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

    def plan_at(self, stamp_ns: int) -> dict[str, Slice]:
        """The plan (frame_id -> slice) of an acquisition stamped ``stamp_ns``."""
        slices = dict(self._slices)
        for start, plan in self._plans:
            if start <= stamp_ns:
                slices.update(plan)
        return slices

    def add_image(self, frame_id: str, stamp_ns: int, pixels: np.ndarray) -> list[Acquisition]:
        """Add one image; the acquisitions it completes, oldest first."""
        if frame_id not in self.frame_ids:
            raise ValueError(f"frame_id {frame_id!r} is no slice of the plan {sorted(self.frame_ids)}")
        if stamp_ns <= self.last_stamp_ns:
            raise ValueError(f"stamped {stamp_ns} ns, not after the last acquisition ({self.last_stamp_ns} ns)")
        self._pending.setdefault(stamp_ns, {})[frame_id] = pixels
        done = [self._complete(s) for s in sorted(self._pending) if s < stamp_ns]  # a later one began
        if set(self._pending[stamp_ns]) >= set(self.plan_at(stamp_ns)):
            done.append(self._complete(stamp_ns))
        return done

    def flush(self) -> list[Acquisition]:
        """The acquisitions still incomplete (the end of a session), oldest first."""
        return [self._complete(s) for s in sorted(self._pending)]

    def _complete(self, stamp_ns: int) -> Acquisition:
        self.last_stamp_ns = max(self.last_stamp_ns, stamp_ns)
        slices = self.plan_at(stamp_ns)
        while self._plans and self._plans[0][0] <= self.last_stamp_ns:  # in force from now on
            self._slices.update(self._plans.pop(0)[1])
        return Acquisition(stamp_ns, self._pending.pop(stamp_ns), self.currents_at(stamp_ns), slices)
