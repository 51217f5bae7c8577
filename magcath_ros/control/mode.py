"""The loop's mode: one enum, and the rule that decides it in one place.

The mode (``LoopState.status``) follows from what the parts of the controller know, in
this order of precedence (the first that holds):

======================  =====================================================================
``no target``           no target yet
``failed``              the inverse did not converge (or the corrected target is invalid): the
                        last command stays
``not settling``        held at rest: a recovery did not bring the model and the catheter together
``recovering``          on the way to rest and back (:mod:`.recovery`)
``no measurement``      none accepted for ``stale_after`` s: the command is the model's with the
                        last estimate
``settled``             :mod:`.settling` (with the measurement's covariance: in the directions the
                        images measure, and the reason says so; with ``settle_swing``, also once
                        the swing the dynamic model predicts has died down: until then the
                        reason of ``settling`` and ``not settling`` names it)
``out of reach``        the aim is beyond the model's reach: the currents of the closest tip found
                        are commanded, with the corrections' pull
``not settling``        not settled ``settle_timeout_frames`` frames after the target was set
``settling``            otherwise
======================  =====================================================================
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Mode(enum.Enum):
    """The loop's status; ``value`` is the name the diagnostics carry."""

    NO_TARGET = "no target"
    SETTLING = "settling"
    SETTLED = "settled"
    NOT_SETTLING = "not settling"
    OUT_OF_REACH = "out of reach"
    RECOVERING = "recovering"
    NO_MEASUREMENT = "no measurement"
    FAILED = "failed"


@dataclass(frozen=True)
class Facts:
    """What the mode is decided from (SI units): the controller gathers them from its parts."""

    has_target: bool
    failure: str  # why the last inverse failed ("": it did not)
    gave_up: str  # why the catheter is held at rest ("": it is not)
    recovering: str  # why the loop is recovering ("": it is not)
    since_accepted: float  # s since the last accepted measurement (inf: none yet)
    settled: bool
    out_of_reach: bool  # the corrections ended at the closest tip found
    aim_error: float  # m: the commanded tip's distance from the aim
    mean_error: float | None  # m: the mean measured error (settling)
    frames_since_target: int
    feedback: bool
    stale_after: float
    settle_tolerance: float
    settle_timeout_frames: int
    unmeasured_sigma: float = 0.0  # m: the largest sigma along a direction the settle test did not judge
    swinging: bool = False  # the swing is judged and the one the dynamic model predicts is beyond settle_swing
    predicted_swing: float = 0.0  # m: the largest swing the dynamic model predicts over the settle test's frames
    settle_swing: float = 0.0  # m: the swing within which the loop may be settled (0: not judged)


def decide(facts: Facts) -> tuple[Mode, str]:
    """The mode and a sentence saying why (the table of the module docstring, top to bottom)."""
    if not facts.has_target:
        return Mode.NO_TARGET, "no target yet"
    if facts.failure:
        return Mode.FAILED, facts.failure
    measured = "" if facts.mean_error is None else f"; measured error {facts.mean_error * 1e3:.2f} mm"
    if facts.swinging:
        measured += (f"; the model predicts the catheter still swings by {facts.predicted_swing * 1e3:.2f} mm "
                     f"(settle_swing {facts.settle_swing * 1e3:g} mm)")  # fmt: skip
    if facts.gave_up:
        return Mode.NOT_SETTLING, facts.gave_up
    if facts.recovering:
        return Mode.RECOVERING, (
            f"{facts.recovering}: the catheter is on another equilibrium than the model's; returning to "
            "rest to approach the target again"
        )
    if facts.since_accepted > facts.stale_after:
        age = "none yet" if math.isinf(facts.since_accepted) else f"none for {facts.since_accepted:.2f} s"
        reason = f"no measured tip accepted ({age}); the command is the model's and the last estimate"
        return Mode.NO_MEASUREMENT, reason
    if facts.settled:
        if facts.unmeasured_sigma > 0.0:
            return Mode.SETTLED, (
                f"within {facts.settle_tolerance * 1e3:g} mm in the measured directions (the image plane){measured}; "
                f"not judged out of them, where the tracker's sigma is {facts.unmeasured_sigma * 1e3:.1f} mm"
            )
        return Mode.SETTLED, f"within {facts.settle_tolerance * 1e3:g} mm{measured}"
    if facts.out_of_reach:
        return Mode.OUT_OF_REACH, (
            f"the {'corrected ' if facts.feedback else ''}target is beyond the model's reach: the "
            f"commanded tip is {facts.aim_error * 1e3:.2f} mm from it{measured}"
        )
    if facts.frames_since_target > facts.settle_timeout_frames:
        return Mode.NOT_SETTLING, (
            f"not within {facts.settle_tolerance * 1e3:g} mm after {facts.frames_since_target} frames{measured}"
        )
    return Mode.SETTLING, f"{facts.frames_since_target} frames since the target{measured}"
