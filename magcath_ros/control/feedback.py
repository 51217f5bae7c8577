"""The feedback controller: the measured tip on the target, with the model doing the work.

The design. The model knows how the catheter moves (its Jacobian, and its inverse,
:class:`~magcath_ros.model.InverseSolver`); what it gets wrong is where the tip is,
by a few millimetres that change slowly with the shape (E, rest shape, coil places).
So the loop estimates that error, and aims off by it:

* **The model error** ``d`` (m, base frame) is the measured tip minus the model's
  prediction *for the currents in force at the image time* (the commands are kept with
  their times, so latency and rate-limited ramps are accounted for exactly).
* **A Kalman filter** estimates ``d`` at the command's destination (the model's tip for
  the desired currents). The model error is treated as a smooth field over the workspace
  of size ``model_error`` and correlation length ``model_error_length``: when the
  destination moves by ``s`` the estimate relaxes towards the running mean of all
  estimates by ``1 - rho(s)``, ``rho(s) = exp(-s^2 / 2 l^2)``, and its variance towards
  ``model_error^2``; it drifts by ``model_error_drift`` per frame; a frame is weighted
  against the tracking noise ``tracking_noise^2`` plus the decorrelation of where it was
  taken (an image taken during a ramp says little about the error where the ramp ends);
  an innovation larger than the filter expects (beyond its 99th percentile) widens the
  prior. The gain is capped at ``max_gain``, except for the first frame at a destination
  far from every frame so far (then up to 1: the image is all the filter knows there). A
  tip held still gets a gain that falls to 0.1-0.2: the noise is averaged away.
* **The command**: for a new target the full inverse (from the last command, so it stays
  on the catheter's branch); for each new estimate a few damped least-squares steps on
  the model's Jacobian from the last command towards ``target - d`` (the smallest change
  of currents; no wandering along the null space of six coils for three degrees of
  freedom, where the model error itself changes), pulled towards the currents of the
  target's full inverse with the weight ``reference_weight`` relative to ``|J|``; when
  those steps stall at a current limit, the full inverse looks once per target for other
  currents. The pull is for the weak directions of the Jacobian: near the edge of its
  reach the tip moves 5-35 mm per A in the weakest direction against 400-1100 mm per A
  in the strongest (the singular values of ``G`` at the benchmark's 20 targets), so a
  correction of a few tenths of a millimetre there (as much as the tracking noise moves
  the estimate) takes tens of milliamperes, and the model's error for such moves is
  large: ``M = F G^+ - I`` has a largest singular value of 0.2-1.75 at those targets
  while the eigenvalues of ``F G^+`` lie in 0.5-1.4 (``M`` is far from normal: a move in
  a weak direction shows up in a strong one). The pull leaves part of a correction in
  those directions undone instead; whether the aim is within reach is judged without
  it. (``reference_weight`` 0.01 is tuned on the benchmark: 0.005 and 0.02 did worse than
  none, see the README.) Then the rate limit
  (``max_current_rate``, A/s) scales the whole step, so the currents move on a straight
  line, the load path the model's warm solves follow; always within the coils' limits.

Why it is stable. Let ``F`` and ``G`` be the true and the model's tip Jacobians. With one
frame of latency and the filter gain ``K`` the linearised loop is
``d[k+1] = (1 - K) d[k] - K M d[k-1] + K d_true`` with ``M = F G^+ - I``, the model's
relative Jacobian error (each correction moves the catheter, and so the error it sees),
so per eigenvalue ``mu`` of ``M`` the characteristic polynomial is
``z^2 - (1 - K) z + K mu``. By Jury's test it is stable for every ``0 < K <= K_max`` when
a real ``mu`` lies in ``-1 < mu < 1 / K_max``: for ``K_max = 0.5`` the eigenvalues of
``F G^+`` may lie anywhere in ``(0, 3)``. The model may overstate how far a current moves the tip by any factor, and
understate it by up to 3, as long as it does not point the wrong way. E +-30 % scales the
Jacobian by about 0.77-1.43, and the eigenvalues of ``F G^+`` measured on the default
as-built catheter lie in 0.55-1.95, with small imaginary parts. There the contraction per
frame is at most 0.79 for real eigenvalues and 0.83 with those imaginary parts. A single
step with ``K = 1`` (a fresh destination) contracts for ``|mu| < 1``. With ``M = 0`` the
latency drops out, because the prediction is for the image's own currents (a Smith
predictor). The estimate integrates the measured error, so the steady-state error is zero
where the aim is reachable, except for what the pull leaves in the weak directions; the
rest shape, E and the coil places enter only through ``d`` and ``M``. The pull only lowers
the loop's gain in the weak directions (a share ``s^2 / (s^2 + (w |J|)^2)`` of a
correction is made along a direction of singular value ``s``), which keeps ``K`` within
``(0, K_max]`` where the test above holds.

Where the model and the catheter part ways for good (the catheter has several equilibria
for the same currents, and may sit on another one than the model's), the measurements land
farther than ``max_jump`` from the prediction, or the estimate runs to its bound
``max_offset``. After ``resync_after`` such frames in a row, or at the bound, the
controller recovers: the currents ramp to zero (the rest shape is unique),
and once a measurement at rest agrees with the model, the target is approached again
from rest, on the load path the model's cold solve follows. The images taken on the way
to rest show the other equilibrium: they teach the filter nothing. Once per target; if
the measurements disagree again, or ``resync_after`` images in a row still disagree at
rest (the model does not describe this catheter, or the tracking is wrong; one outlier
is not enough), it holds the catheter at rest and says so. A new target tries again.

Status (``LoopState.status``): ``settling``, ``settled`` (the mean of the last
``settle_frames`` measured errors within ``settle_tolerance``, and none of those frames
farther than that plus the tracking noise's 99th percentile, so that a tip passing through
the target is not settled; left again above twice the tolerance), ``not settling`` (not
settled ``settle_timeout_frames`` frames after the target was set, or held at rest because
a recovery did not bring the model and the catheter together), ``out of reach`` (the aim
is beyond the model's reach: the currents of the closest tip found are commanded, with the
corrections' pull), ``recovering`` (on the way to rest and back, see above),
``no measurement`` (none accepted for ``stale_after`` s: the command is the model's with
the last estimate), ``failed`` (the inverse did not converge: the last command stays),
``no target``.

Every measurement is checked (:class:`Verdict`): one in another frame, non-finite,
older than ``stale_after`` s, out of order, or farther than ``max_jump`` m from the
prediction (the model's, corrected by ``d``) is not used, and the verdict says why.

Steppable in any clock (s): the caller passes the time to every call. No ROS.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from magcath_ros.model import InverseResult, InverseSolver, Solution

NO_TARGET = "no target"
SETTLING = "settling"
SETTLED = "settled"
NOT_SETTLING = "not settling"
OUT_OF_REACH = "out of reach"
RECOVERING = "recovering"
NO_MEASUREMENT = "no measurement"
FAILED = "failed"
STATUSES = (NO_TARGET, SETTLING, SETTLED, NOT_SETTLING, OUT_OF_REACH, RECOVERING, NO_MEASUREMENT, FAILED)

#: Verdict kinds that deserve a warning (the others are normal).
WARNING_KINDS = frozenset({"frame", "not finite", "stale", "jump", "no prediction"})

#: Weight of each new estimate in their running mean over the workspace (the prior far from any frame).
MEAN_OFFSET_RATE = 0.02

#: Corrections in a row that end short of the aim before the aim counts as out of reach.
OUT_OF_REACH_STALLS = 3

#: The 99th percentile of chi-square with 3 degrees of freedom: |noise|^2 / tracking_noise^2 of one
#: frame lies below it on 99 % of the frames.
CHI2_3DOF_99 = 11.34

#: Normalised innovation (|y|^2 / 3 of its expected variance) above which the filter widens its prior:
#: the 99th percentile over 3, so that a filter whose model holds widens on 1 % of the frames. (At
#: 2.0, 11 % of the frames did: a settled loop then chased the tracking noise, and within 1 mm in 10
#: frames fell from 94 % to 88 % over 10 noise seeds.)
INNOVATION_GATE = CHI2_3DOF_99 / 3.0


@dataclass(frozen=True)
class FeedbackConfig:
    """The controller's settings (SI units), validated on construction naming the bad field.

    ``feedback`` False runs the same controller open loop: the model's currents for the
    target, with the same limits, checks and status, and no correction.
    """

    feedback: bool = True
    tracking_noise: float = 5e-4  # m per axis: the noise the filter weighs a frame against
    model_error: float = 3e-3  # m: typical size of the model error (per axis), before any frame
    model_error_length: float = 0.06  # m: tip motion over which the model error changes by its size
    model_error_drift: float = 1e-4  # m per frame: how much the model error may drift with the tip still
    max_gain: float = 0.5  # 1: the filter's largest gain (the stability margin, module docstring)
    max_offset: float = 0.03  # m: the largest model error believed
    max_current_rate: float = 0.5  # A/s: the largest rate of change of any current
    stale_after: float = 0.5  # s: a measurement older than this (image time to now) is ignored
    max_jump: float = 0.02  # m: a measurement farther than this from the prediction is rejected
    resync_after: int = 3  # jumps in a row that mean the catheter is on another equilibrium
    settle_tolerance: float = 1e-3  # m: the mean measured error of a settled loop
    settle_frames: int = 3  # frames averaged for "settled"
    settle_timeout_frames: int = 20  # frames after a new target before "not settling"
    correction_damping: float = 0.02  # 1: damping of a correction step, relative to |J|
    correction_tolerance: float = 2e-4  # m: a correction that misses the aim by more is out of reach
    correction_steps: int = 6  # damped least-squares steps allowed per correction
    reference_weight: float = 0.01  # 1: a correction's pull towards the target's inverse currents, relative to |J|
    max_step_interval: float = 0.1  # s: the longest interval the rate limit credits to one step
    base_frame: str = "catheter_base"

    def __post_init__(self) -> None:
        positive = ("max_offset", "max_current_rate", "stale_after", "max_jump", "settle_tolerance",
                    "max_step_interval", "model_error", "model_error_length", "correction_damping",
                    "correction_tolerance")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in ("tracking_noise", "model_error_drift", "reference_weight"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if not 0.0 < self.max_gain <= 1.0:
            raise ValueError(f"max_gain must lie in (0, 1], got {self.max_gain!r}")
        for name in ("resync_after", "settle_frames", "settle_timeout_frames", "correction_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not self.base_frame:
            raise ValueError("base_frame must not be empty")


@dataclass(frozen=True)
class TipMeasurement:
    """A tracked tip: ``position`` (m, 3) in ``frame_id``, of the image taken at ``stamp`` (s)."""

    position: Sequence[float] | np.ndarray
    stamp: float
    frame_id: str


@dataclass(frozen=True)
class Verdict:
    """What the controller did with a measurement: ``kind`` is ``accepted`` or why not."""

    kind: str
    message: str

    @property
    def accepted(self) -> bool:
        return self.kind == "accepted"

    @property
    def warn(self) -> bool:
        """Whether it deserves a warning (another frame, not finite, stale, a jump, no prediction)."""
        return self.kind in WARNING_KINDS


@dataclass(frozen=True)
class LoopState:
    """A snapshot of the loop (SI units, base frame). ``measured_error`` is the distance
    from the last accepted measured tip to the target, ``mean_error`` the norm of the
    mean of the last ``settle_frames`` measured error vectors since the target was set
    (``None`` before that many); ``offset`` the model error estimate ``d``."""

    status: str
    reason: str
    target: np.ndarray | None
    measured_tip: np.ndarray | None
    measured_stamp: float | None
    measured_error: float | None
    mean_error: float | None
    frames_since_target: int
    offset: np.ndarray
    gain: float
    commanded: np.ndarray
    desired: np.ndarray
    rate_limited: bool
    at_limit: bool
    inverse_status: str
    recoveries: int
    counts: dict[str, int] = field(default_factory=dict)


@dataclass
class _Command:
    """A command in force from ``time`` (s): its currents (A) and, once solved, the model's equilibrium."""

    time: float
    currents: np.ndarray
    solution: Solution | None = None


class FeedbackController:
    """Closed-loop tip control on a :class:`~magcath_ros.model.InverseSolver` (module docstring).

    Use: ``set_field(B)``, ``set_target(p, None, t)``; for every tracked frame
    ``add_measurement(TipMeasurement(...), t)`` (its :class:`Verdict` says whether it was
    used); call ``step(t)`` regularly (e.g. every 10 ms): it solves what changed and
    returns the next rate-limited command (A, coil order), or ``None`` when the command
    stays. ``state(t)`` is the status.
    """

    def __init__(self, inverse: InverseSolver, config: FeedbackConfig | None = None) -> None:
        self.inverse = inverse
        self.model = inverse.model
        self.config = config or FeedbackConfig()
        n = len(self.model.coil_names)
        self.max_currents = np.asarray(self.model.max_currents, dtype=float)
        # Commands.
        self._commanded = np.zeros(n)
        self._desired = np.zeros(n)
        self._desired_solution: Solution | None = None
        self._history: deque[_Command] = deque([_Command(-math.inf, np.zeros(n))])
        self._last_step: float | None = None
        self.commands = 0
        self.limit_hits = 0  # commands with a current at its limit
        # Target and solving.
        self._field: np.ndarray | None = None
        self._target: np.ndarray | None = None
        self._direction: np.ndarray | None = None
        self._target_time = -math.inf
        self._needs_inverse = False  # a new target or field: the full inverse
        self._needs_correction = False  # a new model error estimate: a small correction
        self._result: InverseResult | None = None
        self._reference: np.ndarray | None = None  # A: the last full inverse's currents (corrections pull to them)
        self._inverse_status = ""
        self._aim_error = math.inf  # m: how far the model's tip for the command is from the aim
        self._stalls = 0  # corrections in a row that ended short of the aim
        self._searched = False  # whether the full inverse has looked for other currents for this target
        self._failure = ""
        # Recovery from another equilibrium.
        self._jumps = 0  # in a row
        self._jumps_at_rest = 0  # in a row at rest during a recovery: resync_after of them and it gives up
        self._recovering = False
        self._recoveries = 0  # for this target
        self._gave_up = ""
        self._why_recovering = ""
        # The filter.
        self._offset = np.zeros(3)
        self._variance = self.config.model_error**2
        self._mean_offset = np.zeros(3)  # m: the running mean of the estimates over the workspace
        self._gain = 0.0
        self._offset_limited = False
        self._last_destination: np.ndarray | None = None
        # Measurements.
        self._measured: np.ndarray | None = None
        self._measured_stamp = -math.inf
        self._accepted_at = -math.inf
        self._counted_stamp = -math.inf
        self._frames_since_target = 0
        self._errors: list[np.ndarray] = []
        self._settled = False
        self.counts: Counter[str] = Counter()

    # -- inputs --------------------------------------------------------------------

    def set_field(self, field_base: Sequence[float] | np.ndarray) -> None:
        """The scanner field (T, base frame); a new one re-solves the target.

        A new field also builds the inverse's cold-start seeds (about 1.5 s at N = 27), so
        that the first target does not wait for them.
        """
        b = self.model.field_vector(field_base)
        if self._field is not None and np.array_equal(b, self._field):
            return
        self._field = b
        self.inverse.prepare(b)
        self._needs_inverse = self._target is not None and not self._recovering
        for command in self._history:
            command.solution = None  # predicted in the old field

    def set_target(
        self, position: Sequence[float] | np.ndarray, direction: Sequence[float] | np.ndarray | None, t: float
    ) -> None:
        """A new target (m, base frame; optional tip axis) from time ``t`` (s); ``ValueError`` if invalid."""
        self._target, self._direction = self.inverse.check_target(position, direction)
        self._target_time = float(t)
        self._frames_since_target = 0
        self._errors = []
        self._settled = False
        self._recoveries = 0
        self._gave_up = ""
        self._searched = False
        self._needs_inverse = not self._recovering  # a recovery first ends at rest

    def add_measurement(self, measurement: TipMeasurement, now: float) -> Verdict:
        """Check a tracked tip received at ``now`` (s) and, if it passes, use it."""
        config = self.config
        if measurement.frame_id != config.base_frame:
            message = f"measured tip in frame {measurement.frame_id!r}, expected the base frame {config.base_frame!r}"
            return self._verdict("frame", message)
        p = np.asarray(measurement.position, dtype=float)
        stamp = float(measurement.stamp)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not math.isfinite(stamp):
            return self._verdict("not finite", f"measured tip {p.tolist()} at {stamp} s is not a finite position")
        if stamp >= self._target_time and stamp > self._counted_stamp:
            self._frames_since_target += 1
            self._counted_stamp = stamp
        age = now - stamp
        if age > config.stale_after:
            return self._verdict("stale", f"measured tip {age:.3f} s old (stale_after {config.stale_after:g} s)")
        if stamp <= self._measured_stamp:
            return self._verdict("out of order", f"measured tip of {stamp:.3f} s is not newer than the last one used")
        if self._field is None:
            return self._verdict("no field", "no magnetic field yet: no prediction to compare with")
        command = self._command_at(stamp)
        predicted = self._prediction(command)
        if predicted is None:
            return self._verdict("no prediction", "the model did not converge for the currents at the image time")
        innovation = p - (predicted.tip_position + self._offset)
        jump = float(np.linalg.norm(innovation))
        if jump > config.max_jump:
            self._jumps += 1
            at_rest = not np.any(command.currents) and not np.any(self._commanded)
            self._jumps_at_rest = self._jumps_at_rest + 1 if self._recovering and at_rest else 0
            if self._jumps_at_rest >= config.resync_after and not self._gave_up:
                self._gave_up = (
                    f"at rest the measured tip is {jump * 1e3:.1f} mm from the model's prediction (max_jump "
                    f"{config.max_jump * 1e3:g} mm, {self._jumps_at_rest} images in a row): the model does not "
                    "describe this catheter, or the tracking is wrong; holding the catheter at rest"
                )
            elif config.feedback and self._jumps >= config.resync_after and not self._recovering:
                # (open loop only reports: it commands the model's currents)
                self._start_recovery(f"{self._jumps} measured tips in a row farther than max_jump from the prediction")
            return self._verdict(
                "jump", f"measured tip {jump * 1e3:.2f} mm from the prediction (max_jump {config.max_jump * 1e3:g} mm)"
            )
        self._jumps = self._jumps_at_rest = 0
        if self._recovering and not np.any(command.currents) and not np.any(self._commanded):
            self._end_recovery()
        if config.feedback and not self._recovering:
            # (An image taken on the way to rest shows the other equilibrium: nothing to learn from it.)
            self._filter(innovation, predicted.tip_position)
            self._needs_correction = self._target is not None and not self._recovering  # (the filter may start one)
        self._measured, self._measured_stamp, self._accepted_at = p, stamp, float(now)
        if self._target is not None and stamp >= self._target_time:
            self._errors.append(self._target - p)
            self._update_settled()
        return self._verdict("accepted", "used")

    def _verdict(self, kind: str, message: str) -> Verdict:
        self.counts[kind] += 1
        return Verdict(kind, message)

    # -- predictions ---------------------------------------------------------------

    def _command_at(self, stamp: float) -> _Command:
        """The command in force at ``stamp`` (s): the last one commanded before it."""
        command = self._history[0]
        for candidate in self._history:
            if candidate.time < stamp:
                command = candidate
        return command

    def _prediction(self, command: _Command) -> Solution | None:
        """The model's equilibrium for ``command``, solved once, warm along the commands' path."""
        if command.solution is None:
            known = self._desired_solution
            same = known is not None and np.array_equal(known.currents, command.currents)
            if same and np.array_equal(known.field, self._field):
                command.solution = known
            if command.solution is None:
                start = next((c.solution for c in reversed(self._history) if c.solution is not None), known)
                solution = self.model.solve(command.currents, self._field, initial=start)
                if not solution.converged:
                    return None
                command.solution = solution
        return command.solution

    # -- the filter ----------------------------------------------------------------

    def _filter(self, innovation: np.ndarray, predicted: np.ndarray) -> None:
        """One Kalman update of the model error estimate (isotropic, so one variance), gain capped.

        The estimate is the model error at the destination (the desired command's tip). The
        model error is a smooth field over the tip's workspace, of typical size
        ``model_error`` and correlation length ``model_error_length`` (a squared-exponential
        correlation ``rho(s) = exp(-s^2 / 2 l^2)``): when the destination moves by ``s`` the
        estimate relaxes towards the running mean of all estimates by ``1 - rho(s)`` and its
        variance towards ``model_error^2``; an image taken at a distance ``a`` from the
        destination (during a ramp) counts with the extra noise ``(1 - rho(a)^2) model_error^2``.
        """
        config = self.config
        destination = predicted if self._desired_solution is None else self._desired_solution.tip_position
        moved = 0.0 if self._last_destination is None else float(np.linalg.norm(destination - self._last_destination))
        self._last_destination = destination.copy()
        rho = self._correlation(moved)
        relaxed = rho * self._offset + (1.0 - rho) * self._mean_offset
        innovation = innovation - (relaxed - self._offset)  # measured against the relaxed estimate
        self._offset = relaxed
        scale = config.model_error**2
        prior = rho**2 * self._variance + (1.0 - rho**2) * scale + config.model_error_drift**2
        away = self._correlation(float(np.linalg.norm(predicted - destination)))
        noise = config.tracking_noise**2 + (1.0 - away**2) * scale
        if prior + noise <= 0.0:
            self._gain = config.max_gain
        else:
            # An innovation larger than the filter expects means the model error moved (the
            # loop itself moves the catheter, and the error depends on the shape): widen the prior.
            surprise = float(innovation @ innovation) / (3.0 * (prior + noise))
            if surprise > INNOVATION_GATE:
                prior *= surprise / INNOVATION_GATE
            fresh = prior >= 0.5 * scale  # the destination is far from every frame so far
            self._gain = min(prior / (prior + noise), 1.0 if fresh else config.max_gain)
        self._variance = (1.0 - self._gain) ** 2 * prior + self._gain**2 * noise  # Joseph form: any gain
        offset = self._offset + self._gain * innovation
        size = float(np.linalg.norm(offset))
        self._offset_limited = size > config.max_offset
        self._offset = offset * (config.max_offset / size) if self._offset_limited else offset
        self._mean_offset += MEAN_OFFSET_RATE * (self._offset - self._mean_offset)
        if self._offset_limited and not self._recovering:
            # No model error is that large: the catheter sits on another equilibrium.
            self._start_recovery(f"the model error estimate reached max_offset = {config.max_offset * 1e3:g} mm")

    def _correlation(self, distance: float) -> float:
        length = self.config.model_error_length
        return math.exp(-0.5 * (distance / length) ** 2)

    # -- recovery from another equilibrium -------------------------------------------

    def _start_recovery(self, why: str) -> None:
        """The catheter is not on the model's equilibrium (``why``): back to rest (once per target)."""
        self._recovering = True
        self._why_recovering = why
        self._offset_limited = False
        self._needs_inverse = self._needs_correction = False
        if self._recoveries >= 1:
            self._gave_up = f"the catheter left the model's equilibrium again ({why}): holding it at rest"
        self._recoveries += 1
        # What the filter learnt belongs to the other equilibrium: start afresh.
        self._offset, self._mean_offset = np.zeros(3), np.zeros(3)
        self._variance, self._last_destination = self.config.model_error**2, None
        self._desired = np.zeros_like(self._desired)
        self._desired_solution = None
        self.inverse.reset()  # the next inverse is cold: the load path from rest

    def _end_recovery(self) -> None:
        """At rest and the model agrees: approach the target again, cold (unless given up)."""
        self._recovering = False
        self._jumps = 0
        if self._gave_up:
            return
        self._result = None
        self._needs_inverse = self._target is not None

    # -- stepping ------------------------------------------------------------------

    def step(self, t: float) -> np.ndarray | None:
        """Solve what changed, then move the command towards the solution at the rate limit.

        Returns the new command (A, coil order), or ``None`` when it did not change.
        """
        if self._target is not None and self._field is not None and not self._gave_up:
            if self._needs_inverse:
                self._solve()
            elif self._needs_correction:
                self._correct()
        dt = 0.0 if self._last_step is None else min(max(t - self._last_step, 0.0), self.config.max_step_interval)
        self._last_step = float(t)
        delta = self._desired - self._commanded
        largest = float(np.max(np.abs(delta)))
        if largest == 0.0 or dt == 0.0:
            return None
        limit = self.config.max_current_rate * dt
        if largest > limit:
            delta *= limit / largest  # every current in proportion: a straight line in current space
        self._commanded = np.clip(self._commanded + delta, -self.max_currents, self.max_currents)
        if largest <= limit:
            self._commanded = self._desired.copy()
        reached = self._desired_solution is not None and np.array_equal(self._commanded, self._desired)
        self._history.append(_Command(float(t), self._commanded.copy(), self._desired_solution if reached else None))
        self._prune_history(t)
        self.commands += 1
        if np.any(np.abs(self._commanded) >= self.max_currents * (1.0 - 1e-9)):
            self.limit_hits += 1
        return self._commanded.copy()

    def _prune_history(self, t: float) -> None:
        """Keep the commands that can still have been in force for a measurement that is not stale."""
        horizon = t - self.config.stale_after - 1.0
        while len(self._history) > 1 and self._history[1].time < horizon:
            self._history.popleft()

    def _aim(self) -> np.ndarray:
        """The target the model is asked for: the target less the model error estimate (open loop: the target)."""
        return self._target - self._offset if self.config.feedback else self._target

    def _solve(self) -> None:
        """The full inverse for the aim, from the desired currents (cold before any command)."""
        self._needs_inverse = self._needs_correction = False
        aim = self._aim()
        previous = self.inverse.last_solution
        initial = self._desired if self._result is not None else None
        try:
            result = self.inverse.solve(aim, self._field, self._direction, initial=initial)
        except ValueError as exc:  # a corrected target behind the clamp: the estimate is wrong
            self.inverse.last_solution = previous
            self._failure = f"the corrected target {np.round(aim * 1e3, 2).tolist()} mm is invalid: {exc}"
            return
        self._result = result
        if result.status == "failed":
            self.inverse.last_solution = previous
            self._failure = f"the inverse failed: {result.reason}; the last command stays"
            return
        self._failure = ""
        self._inverse_status = result.status
        self._stalls = 0
        self._aim_error = result.position_error
        self._desired = result.current_vector
        self._desired_solution = result.solution
        self._reference = result.current_vector.copy()  # what the corrections are pulled towards

    def _correct(self) -> None:
        """Follow a new model error estimate with small steps from the desired equilibrium.

        Damped least-squares steps on the model's tip Jacobian (Levenberg-Marquardt: the
        damping grows when a step does not reduce the aim's residual), bounded by the
        current limits, pulled towards the currents of the target's full inverse
        (``reference_weight``), each verified by a warm forward solve, at most
        ``correction_steps`` per call. The pull leaves part of the aim's residual in the weak
        directions of the Jacobian (module docstring); whether the aim is within reach is
        judged without it: the same steps without the pull, not commanded. When the
        residual stays above ``correction_tolerance`` without the pull for
        ``OUT_OF_REACH_STALLS`` corrections in a row, the aim is out of reach and the command
        is the closest tip found (with the pull); if a current is at its limit then, the full
        inverse (global: other currents, its seeds) first looks, once per target, for
        currents that reach it.
        """
        self._needs_correction = False
        solution = self._desired_solution
        if solution is None or self._direction is not None:
            self._solve()
            return
        aim = self._aim()
        ramping = not np.array_equal(self._commanded, self._desired)  # the catheter is not there yet
        error = float(np.linalg.norm(aim - solution.tip_position))
        solution, error = self._descend(solution, aim, error, self.config.reference_weight)
        self._aim_error = error
        self._desired = solution.currents.copy()
        self._desired_solution = solution
        self.inverse.last_solution = solution  # the inverse's warm state follows the command
        if error <= self.config.correction_tolerance:
            self._stalls, self._inverse_status = 0, "reached"
            return
        if ramping:
            self._inverse_status = "approaching"
            return
        tolerance = self.config.correction_tolerance
        if self.config.reference_weight > 0.0 and self._descend(solution, aim, error, 0.0)[1] <= tolerance:
            # Within reach, and short of it only by the pull: in a weak direction of the Jacobian,
            # where reaching the aim would move the currents far from the inverse's.
            self._stalls, self._inverse_status = 0, "approaching"
            return
        # Short of the aim. Once that persists with a current at its limit the local steps are
        # stuck there: the full inverse looks, once per target, for other currents.
        self._stalls += 1
        at_limit = bool(np.any(np.abs(self._desired) >= self.max_currents * (1.0 - 1e-6)))
        if self._stalls >= OUT_OF_REACH_STALLS and at_limit and not self._searched:
            self._searched = True  # once per target: each search may move the currents far
            self._solve()
            self._stalls = OUT_OF_REACH_STALLS if self._inverse_status == "closest" else 0
        else:
            self._inverse_status = "closest" if self._stalls >= OUT_OF_REACH_STALLS else "approaching"

    def _descend(self, solution: Solution, aim: np.ndarray, error: float, pull: float) -> tuple[Solution, float]:
        """Up to ``correction_steps`` damped steps from ``solution`` towards ``aim`` (m), ``error``
        its distance; a step is kept only if the tip gets closer. Returns the last kept and its error."""
        damping = self.config.correction_damping
        for _ in range(self.config.correction_steps):
            if error <= self.inverse.tolerance:
                break
            jacobian = self.model.tip_jacobian(solution)[:3]
            step = self._damped_step(jacobian, aim - solution.tip_position, solution.currents, damping, pull)
            trial = self.model.solve(solution.currents + step, self._field, initial=solution)
            trial_error = float(np.linalg.norm(aim - trial.tip_position)) if trial.converged else math.inf
            if trial.stable and trial_error < error:
                stalled = trial_error > 0.9 * error
                solution, error = trial, trial_error
                damping = max(damping / 2.0, self.config.correction_damping)
                if stalled:
                    break
            else:
                damping *= 4.0
        return solution, error

    def _damped_step(
        self, jacobian: np.ndarray, residual: np.ndarray, currents: np.ndarray, relative_damping: float, pull: float
    ) -> np.ndarray:
        """argmin |J d - r|^2 + (c |J|)^2 |d|^2 + (w |J|)^2 |i + d - i_ref|^2 within the current
        limits (bounded least squares): ``c`` the damping, ``w`` the ``pull`` towards the
        reference currents ``i_ref`` (the last full inverse's; no pull before one)."""
        n = len(currents)
        scale = max(float(np.linalg.norm(jacobian)), 1e-12)
        lower = np.minimum(-self.max_currents - currents, 0.0)
        upper = np.maximum(self.max_currents - currents, 0.0)
        rows, rhs = [jacobian, relative_damping * scale * np.eye(n)], [residual, np.zeros(n)]
        if pull > 0.0 and self._reference is not None:
            rows.append(pull * scale * np.eye(n))
            rhs.append(pull * scale * (self._reference - currents))
        step = lsq_linear(np.vstack(rows), np.concatenate(rhs), bounds=(lower, upper), method="bvls").x
        return np.clip(step, lower, upper)

    # -- status --------------------------------------------------------------------

    def _update_settled(self) -> None:
        """Settled: the mean of the last ``settle_frames`` measured error vectors within
        ``settle_tolerance`` (the mean averages the tracking noise out), and each of those
        frames within it plus the noise's 99th percentile. The mean alone cancels for a tip
        that passes through the target (6 mm short, then 2 mm beyond twice, is a mean of
        0.7 mm); each frame's bound is what the noise allows a tip within the tolerance.
        Once settled, both bounds use twice the tolerance."""
        mean = self._mean_error()
        if mean is not None:
            tolerance = (2.0 if self._settled else 1.0) * self.config.settle_tolerance
            farthest = float(np.max(np.linalg.norm(self._errors[-self.config.settle_frames :], axis=1)))
            noise = math.sqrt(CHI2_3DOF_99) * self.config.tracking_noise
            self._settled = mean <= tolerance and farthest <= tolerance + noise

    def _mean_error(self) -> float | None:
        n = self.config.settle_frames
        if len(self._errors) < n:
            return None
        return float(np.linalg.norm(np.mean(self._errors[-n:], axis=0)))

    def _status(self, t: float) -> tuple[str, str]:
        config = self.config
        if self._target is None:
            return NO_TARGET, "no target yet"
        if self._failure:
            return FAILED, self._failure
        mean = self._mean_error()
        measured = "" if mean is None else f"; measured error {mean * 1e3:.2f} mm"
        if self._gave_up:
            return NOT_SETTLING, self._gave_up
        if self._recovering:
            return RECOVERING, (
                f"{self._why_recovering}: the catheter is on another equilibrium than the model's; returning to "
                "rest to approach the target again"
            )
        if t - self._accepted_at > config.stale_after:
            age = "none yet" if math.isinf(self._accepted_at) else f"none for {t - self._accepted_at:.2f} s"
            return NO_MEASUREMENT, f"no measured tip accepted ({age}); the command is the model's and the last estimate"
        if config.feedback and self._offset_limited:
            return NOT_SETTLING, (
                f"the model error estimate is at its bound max_offset = {config.max_offset * 1e3:g} mm{measured}"
            )
        if self._settled:
            return SETTLED, f"within {config.settle_tolerance * 1e3:g} mm{measured}"
        if self._inverse_status == "closest":
            return OUT_OF_REACH, (
                f"the {'corrected ' if config.feedback else ''}target is beyond the model's reach: the "
                f"commanded tip is {self._aim_error * 1e3:.2f} mm from it{measured}"
            )
        if self._frames_since_target > config.settle_timeout_frames:
            return NOT_SETTLING, (
                f"not within {config.settle_tolerance * 1e3:g} mm after {self._frames_since_target} frames{measured}"
            )
        return SETTLING, f"{self._frames_since_target} frames since the target{measured}"

    def state(self, t: float) -> LoopState:
        """The loop's status at time ``t`` (s)."""
        status, reason = self._status(t)
        measured_error = None
        if self._measured is not None and self._target is not None:
            measured_error = float(np.linalg.norm(self._target - self._measured))
        return LoopState(
            status=status,
            reason=reason,
            target=None if self._target is None else self._target.copy(),
            measured_tip=None if self._measured is None else self._measured.copy(),
            measured_stamp=None if self._measured is None else self._measured_stamp,
            measured_error=measured_error,
            mean_error=self._mean_error(),
            frames_since_target=self._frames_since_target,
            offset=self._offset.copy(),
            gain=self._gain,
            commanded=self._commanded.copy(),
            desired=self._desired.copy(),
            rate_limited=not np.array_equal(self._commanded, self._desired),
            at_limit=bool(np.any(np.abs(self._commanded) >= self.max_currents * (1.0 - 1e-9))),
            inverse_status=self._inverse_status,
            recoveries=self._recoveries,
            counts=dict(self.counts),
        )

    @property
    def last_result(self) -> InverseResult | None:
        """The last full inverse's result (for the aim)."""
        return self._result

    @property
    def commanded(self) -> np.ndarray:
        return self._commanded.copy()
