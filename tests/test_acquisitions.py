"""Images grouped into acquisitions, each with the currents delivered at its time (control/acquisitions.py)."""

from __future__ import annotations

import numpy as np
import pytest

from magcath_ros.control.acquisitions import Acquisitions
from magcath_ros.control.slice_follower import slice_through
from magcath_ros.imaging.slices import CORONAL, SAGITTAL

PIXELS = np.zeros((4, 4), dtype=np.float32)


def test_an_acquisition_is_complete_once_every_planned_slice_arrived():
    acquisitions = Acquisitions(2, [CORONAL, SAGITTAL])
    assert acquisitions.add_image("coronal", 100, PIXELS) == []
    (done,) = acquisitions.add_image("sagittal", 100, PIXELS + 1)
    assert done.stamp_ns == 100 and sorted(done.images) == ["coronal", "sagittal"]
    assert done.images["sagittal"][0, 0] == 1.0


def test_a_lost_slice_completes_the_acquisition_when_the_next_one_begins():
    acquisitions = Acquisitions(2, [CORONAL, SAGITTAL])
    acquisitions.add_image("coronal", 100, PIXELS)
    (done,) = acquisitions.add_image("coronal", 200, PIXELS)
    assert done.stamp_ns == 100 and list(done.images) == ["coronal"]
    (last,) = acquisitions.flush()
    assert last.stamp_ns == 200 and acquisitions.flush() == []


def test_each_acquisition_takes_the_currents_delivered_at_its_time():
    acquisitions = Acquisitions(2, [CORONAL])
    acquisitions.add_currents(50, np.array([0.1, 0.0]))
    acquisitions.add_currents(150, np.array([0.2, 0.0]))
    (first,) = acquisitions.add_image("coronal", 100, PIXELS)
    (second,) = acquisitions.add_image("coronal", 150, PIXELS)
    assert first.currents.tolist() == [0.1, 0.0] and second.currents.tolist() == [0.2, 0.0]
    assert Acquisitions(2, [CORONAL]).currents_at(10).tolist() == [0.0, 0.0]  # before any: zero


def test_a_slice_not_in_the_plan_and_an_image_older_than_the_last_acquisition_are_refused():
    acquisitions = Acquisitions(1, [CORONAL])
    with pytest.raises(ValueError, match=r"frame_id 'axial' is no slice of the plan \['coronal'\]"):
        acquisitions.add_image("axial", 100, PIXELS)
    acquisitions.add_image("coronal", 100, PIXELS)
    with pytest.raises(ValueError, match="not after the last acquisition"):
        acquisitions.add_image("coronal", 100, PIXELS)


def test_a_moved_plan_holds_for_the_acquisitions_from_its_time_and_the_earlier_keep_theirs():
    moved = slice_through(CORONAL, (0.0, 0.01, 0.08))
    acquisitions = Acquisitions(1, [CORONAL])
    acquisitions.add_plan([moved], from_ns=200)  # announced before the image of 100 arrived
    assert acquisitions.latest_plan == {"coronal": moved}
    with pytest.raises(ValueError, match="starts before the one announced"):
        acquisitions.add_plan([CORONAL], from_ns=150)
    (before,) = acquisitions.add_image("coronal", 100, PIXELS)
    (after,) = acquisitions.add_image("coronal", 200, PIXELS)
    assert before.slices == {"coronal": CORONAL} and after.slices == {"coronal": moved}
    acquisitions.add_plan([SAGITTAL])  # no time: at once, a slice joining the plan
    assert acquisitions.add_image("coronal", 300, PIXELS) == []  # the sagittal slice of 300 is awaited
    (both,) = acquisitions.add_image("sagittal", 300, PIXELS)
    assert both.slices == {"coronal": moved, "sagittal": SAGITTAL}
