"""The feedback controller: the measured tip on the target, with the model doing the work.

The design. The model knows how the catheter moves (its Jacobian, and its inverse,
:class:`~magcath_ros.model.InverseSolver`); what it gets wrong is where the tip is,
by a few millimetres that change slowly with the shape (E, rest shape, coil places).
So the loop estimates that error, and aims off by it. :class:`FeedbackController` is
thin; each job is a part of its own:

* :mod:`.history` (the Smith predictor): the model error ``d`` (m, base frame) is the
  measured tip minus the model's prediction *for the currents in force at the image
  time* (the commands are kept with their times, so latency and rate-limited ramps are
  accounted for exactly);
* :mod:`.model_error`: a Kalman filter estimates ``d`` at the command's destination, the
  model error treated as a smooth field over the workspace; the gain is capped at
  ``max_gain``; a tip held still gets a low gain: the noise is averaged away; with
  ``use_covariance`` (off by default) each measurement's covariance (the tracker's
  ``catheter/measured_tip_cov``) weighs the update per direction, a matrix Kalman gain
  ``K = P (P + C)^-1`` (:meth:`.ModelErrorFilter.update_weighted`): a direction the images
  do not measure keeps its estimate, and :mod:`.settling` judges only the measured
  directions (the status says "settled ... in the measured directions");
* :mod:`.planner` and :mod:`.corrector`: for a new target the full inverse (from the
  last command, so it stays on the catheter's branch); for each new estimate a few
  bounded damped least-squares steps on the model's Jacobian from the last command
  towards the aim ``target - d``, pulled towards the currents of the target's full
  inverse with the weight ``reference_weight`` relative to ``|J|`` (tuned on the
  closed-loop benchmark: ``bench/results/closed_loop_reference_weight.md``); when those
  steps stall at a current limit, the full inverse looks once per target for other currents;
* :mod:`.rate_limit`: ``max_current_rate`` (A/s) scales the whole step, so the currents
  move on a straight line, the load path the model's warm solves follow; always within
  the coils' limits;
* :mod:`.modal_shaping` (``shaping``, off by default: the quasi-static loop): a catheter
  that swings after a change of current gets its commands shaped (ZV or ZVD,
  :mod:`.shaping`) at the modes of the dynamic model linearised at each target's
  destination; an image taken within ``settle_wait`` s of a command that moved the model's
  tip by more than ``settle_motion`` shows the catheter on its way and corrects nothing
  (verdict ``moving``: it counts for the status);
* :mod:`.observer` (``observe_motion``, off by default): the dynamic model moved by the
  commands sent, so that each image is compared with the model's moving tip at its time,
  not with the equilibrium: the swing the model predicts is no model error (integrated on a
  fixed grid of ``observe_step`` s, so that a late controller step catches up cheaply).
  With ``settle_swing`` the loop is settled only once that swing has died down too: the
  model's moving tip within ``settle_swing`` of the equilibrium of the commands in force,
  sampled every :data:`SWING_SAMPLE` s over the frames the settle test averages. Three
  images a fifth of a second apart with 0.5 mm noise cannot see a swing of a few tenths
  of a millimetre; the model, moved by the same commands, can;
* :mod:`.active_damping` (``damp_modes``, off by default; needs ``observe_motion``): the
  observer's model's velocities in its ``damp_modes`` lowest modes about the destination,
  fed back into the currents (at most ``damp_current`` A a coil) so that each mode gets the
  damping ratio ``damp_ratio`` more: the commands then leave the model, and a catheter like
  it, swinging less after each change, at the control rate rather than the images';
* :mod:`.online_calibration` (``calibrate_online``, off by default): E and a rest tip force
  refitted to the tips measured at each settled target; from the next target on the
  controller uses that catheter (the inverse, the predictions, the dynamic model), its model
  error estimate moved so that the tip it predicts for the commands in force stays;
* :mod:`.recovery`: back to rest when the catheter sits on another equilibrium than the model's;
* :mod:`.settling`: frames since the target and whether the measured tip is settled;
* :mod:`.mode`: the status, an enum, decided in one place from what the parts know.

Why it is stable. Let ``F`` and ``G`` be the true and the model's tip Jacobians. With one
frame of latency and the filter gain ``K`` the linearised loop is
``d[k+1] = (1 - K) d[k] - K M d[k-1] + K d_true`` with ``M = F G^+ - I``, the model's
relative Jacobian error (each correction moves the catheter, and so the error it sees),
so per eigenvalue ``mu`` of ``M`` the characteristic polynomial is
``z^2 - (1 - K) z + K mu``. By Jury's test it is stable for every ``0 < K <= K_max`` when
a real ``mu`` lies in ``-1 < mu < 1 / K_max``: for ``K_max = 0.5`` the eigenvalues of
``F G^+`` may lie anywhere in ``(0, 3)``. The model may overstate how far a current moves
the tip by any factor, and understate it by up to 3, as long as it does not point the
wrong way. A single step with ``K = 1`` (a fresh destination) contracts for ``|mu| < 1``.
With ``M = 0`` the latency drops out, because the prediction is for the image's own
currents (a Smith predictor). The estimate integrates the measured error, so the
steady-state error is zero where the aim is reachable, except for what the pull leaves in
the weak directions; the rest shape, E and the coil places enter only through ``d`` and
``M``. The pull only lowers the loop's gain in the weak directions (a share
``s^2 / (s^2 + (w |J|)^2)`` of a correction is made along a direction of singular value
``s``), which keeps ``K`` within ``(0, K_max]`` where the test above holds.

Status (``LoopState.status``, :class:`~.mode.Mode`): ``settling``, ``settled``,
``not settling``, ``out of reach``, ``recovering``, ``no measurement``, ``failed``,
``no target``; :mod:`.mode` gives their precedence and meaning.

Every measurement is checked (:class:`Verdict`): one in another frame, non-finite,
older than ``stale_after`` s, out of order, or farther than ``max_jump`` m from the
prediction (the model's, corrected by ``d``) is not used, and the verdict says why.

Steppable in any clock (s): the caller passes the time to every call. No ROS.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol

import numpy as np

from magcath_ros.control.active_damping import ModalDamping, ModeInputs
from magcath_ros.control.history import Command, CommandHistory
from magcath_ros.control.modal_shaping import ModalShaper, ModeSource
from magcath_ros.control.mode import Facts, Mode, decide
from magcath_ros.control.model_error import ModelErrorFilter
from magcath_ros.control.observer import Dynamics, MotionObserver
from magcath_ros.control.online_calibration import OnlineCalibration
from magcath_ros.control.planner import CommandPlanner
from magcath_ros.control.rate_limit import RateLimiter
from magcath_ros.control.recovery import Recovery
from magcath_ros.control.settling import Settling
from magcath_ros.control.shaping import ShaperKind
from magcath_ros.model import DeflectionModel, InverseResult, InverseSolver, Solution

NO_TARGET = Mode.NO_TARGET.value
SETTLING = Mode.SETTLING.value
SETTLED = Mode.SETTLED.value
NOT_SETTLING = Mode.NOT_SETTLING.value
OUT_OF_REACH = Mode.OUT_OF_REACH.value
RECOVERING = Mode.RECOVERING.value
NO_MEASUREMENT = Mode.NO_MEASUREMENT.value
FAILED = Mode.FAILED.value
STATUSES = (NO_TARGET, SETTLING, SETTLED, NOT_SETTLING, OUT_OF_REACH, RECOVERING, NO_MEASUREMENT, FAILED)


class DynamicModel(ModeSource, ModeInputs, Dynamics, Protocol):
    """The dynamic model's modes and steps (:class:`magcath_ros.model.dynamics.CatheterDynamics`)."""

    def with_model(self, model: DeflectionModel) -> DynamicModel:
        """The same integrator for another model of the catheter (``calibrate_online``)."""


#: The values of ``FeedbackConfig.shaping``.
SHAPINGS = tuple(kind.value for kind in ShaperKind)

#: Verdict kinds that deserve a warning (the others are normal).
WARNING_KINDS = frozenset({"frame", "not finite", "stale", "jump", "no prediction"})
#: s between the samples of the model's predicted swing (``settle_swing``): about 16 a period of the
#: first bending mode in water (1.3 Hz), so that a sample lies within 12 degrees of each peak.
SWING_SAMPLE = 0.05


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
    shaping: str = "none"  # "none", "zv" or "zvd": input shaping at the destination's modes (needs a mode source)
    shaping_modes: int = 2  # modes of the linearisation at the destination that the shaper cancels
    shape_moves: bool = True  # False: only corrections are shaped, not the ramp to a new target's inverse
    settle_wait: float = 0.0  # s: an image within this after the commands moved the tip corrects nothing (0: off)
    settle_motion: float = 1e-3  # m: the model's tip motion over settle_wait that counts as moving
    observe_motion: bool = False  # compare each image with the dynamic model's moving tip (needs the dynamics)
    observe_step: float = 0.01  # s: the moving tip's integration step, a fixed grid (the node's control period)
    settle_swing: float = 0.0  # m: settled also needs the model's predicted swing within this (observe_motion; 0: off)
    damp_modes: int = 0  # lowest modes damped through the currents by the model's velocities (observe_motion; 0: off)
    damp_ratio: float = 0.3  # 1: the damping ratio damp_modes adds to each of those modes
    damp_current: float = 0.02  # A: the largest current the damping adds to a coil's
    calibrate_online: bool = False  # refit E and a rest tip force to the settled tips at each new target
    use_covariance: bool = False  # weigh each measurement by its covariance, per direction (filter and settling)
    base_frame: str = "catheter_base"

    def __post_init__(self) -> None:
        positive = ("max_offset", "max_current_rate", "stale_after", "max_jump", "settle_tolerance",
                    "max_step_interval", "model_error", "model_error_length", "correction_damping",
                    "correction_tolerance", "settle_motion", "observe_step", "damp_ratio", "damp_current")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in ("tracking_noise", "model_error_drift", "reference_weight", "settle_wait", "settle_swing"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if not 0.0 < self.max_gain <= 1.0:
            raise ValueError(f"max_gain must lie in (0, 1], got {self.max_gain!r}")
        for name in ("resync_after", "settle_frames", "settle_timeout_frames", "correction_steps", "shaping_modes"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.settle_swing > 0.0 and not self.observe_motion:
            raise ValueError("settle_swing needs observe_motion: the swing is the dynamic model's")
        if isinstance(self.damp_modes, bool) or int(self.damp_modes) != self.damp_modes or self.damp_modes < 0:
            raise ValueError(f"damp_modes must be an integer >= 0, got {self.damp_modes!r}")
        if self.damp_modes > 0 and not self.observe_motion:
            raise ValueError("damp_modes needs observe_motion: the velocities damped are the dynamic model's")
        if self.shaping not in SHAPINGS:
            raise ValueError(f"shaping must be one of {', '.join(SHAPINGS)}, got {self.shaping!r}")
        if not self.base_frame:
            raise ValueError("base_frame must not be empty")


@dataclass(frozen=True)
class TipMeasurement:
    """A tracked tip: ``position`` (m, 3) in ``frame_id``, of the image taken at ``stamp`` (s);
    ``covariance`` (m^2, 3x3) its uncertainty, if the tracker gives one (read with ``use_covariance``)."""

    position: Sequence[float] | np.ndarray
    stamp: float
    frame_id: str
    covariance: Sequence[Sequence[float]] | np.ndarray | None = None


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
    shaping: str = ""  # the shaper's design ("": no shaping)
    damping: str = ""  # the active damping's design ("": no damping)
    calibration: str = ""  # the online calibration's last fit ("": calibrate_online off)


class _Work(IntEnum):
    """What the next step solves: a later kind includes the earlier ones."""

    NONE = 0
    CORRECTION = 1  # a new model error estimate: a small correction
    INVERSE = 2  # a new target or field: the full inverse


def _is_covariance(matrix: np.ndarray) -> bool:
    """Whether ``matrix`` is a finite, symmetric, positive semidefinite 3x3 matrix (to rounding)."""
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        return False
    size = max(float(np.max(np.abs(matrix))), 1e-30)
    return (
        bool(np.allclose(matrix, matrix.T, rtol=1e-6, atol=1e-9 * size))
        and float(np.min(np.linalg.eigvalsh(matrix))) >= -1e-9 * size
    )


class FeedbackController:
    """Closed-loop tip control on a :class:`~magcath_ros.model.InverseSolver` (module docstring).

    Use: ``set_field(B)``, ``set_target(p, None, t)``; for every tracked frame
    ``add_measurement(TipMeasurement(...), t)`` (its :class:`Verdict` says whether it was
    used); call ``step(t)`` regularly (e.g. every 10 ms): it solves what changed and
    returns the next rate-limited command (A, coil order), or ``None`` when the command
    stays. ``state(t)`` is the status. The controller owns ``inverse`` (and its warm state).
    """

    def __init__(
        self, inverse: InverseSolver, config: FeedbackConfig | None = None, dynamics: DynamicModel | None = None
    ) -> None:
        self.config = config = config or FeedbackConfig()
        self.model = inverse.model
        self.max_currents = np.asarray(self.model.max_currents, dtype=float)
        self.planner = CommandPlanner(
            inverse, reference_weight=config.reference_weight, correction_damping=config.correction_damping,
            correction_steps=config.correction_steps, correction_tolerance=config.correction_tolerance,
        )  # fmt: skip
        self.history = CommandHistory(self.model, config.stale_after + config.settle_wait + 1.0)
        self.limiter = RateLimiter(self.max_currents, config.max_current_rate, config.max_step_interval)
        self.filter = ModelErrorFilter(config)
        self.recovery = Recovery(config.resync_after, config.max_jump)
        self.settling = Settling(
            config.settle_tolerance, config.settle_frames, config.tracking_noise, config.settle_swing
        )
        if dynamics is None and (config.shaping != ShaperKind.NONE.value or config.observe_motion):
            raise ValueError("shaping and observe_motion need the dynamic model (dynamics)")
        self.shaping: ModalShaper | None = None
        if config.shaping != ShaperKind.NONE.value:
            kind = ShaperKind(config.shaping)
            self.shaping = ModalShaper(kind, dynamics, len(self.max_currents), config.shaping_modes, self.max_currents)
        self.observer: MotionObserver | None = None
        if config.observe_motion:
            keep_for = config.stale_after + 1.0
            self.observer = MotionObserver(dynamics, keep_for, config.observe_step, config.max_current_rate)
        self.damping: ModalDamping | None = None
        if config.damp_modes > 0:
            self.damping = ModalDamping(dynamics, config.damp_modes, config.damp_ratio, config.damp_current)
        self.dynamics = dynamics
        self.calibration = OnlineCalibration(self.model, config.tracking_noise) if config.calibrate_online else None
        self._sent = np.zeros(len(self.max_currents))  # the last command returned (shaped, if shaping)
        self._on_move = False  # ramping to a new target's inverse (not a correction)
        self.commands = 0
        self.limit_hits = 0  # commands with a current at its limit
        self.counts: Counter[str] = Counter()  # verdicts by kind
        self._field: np.ndarray | None = None
        self._target: np.ndarray | None = None
        self._direction: np.ndarray | None = None
        self._work = _Work.NONE
        self._measured: np.ndarray | None = None  # the last accepted measured tip
        self._measured_stamp = -math.inf
        self._accepted_at = -math.inf

    # -- inputs --------------------------------------------------------------------

    def set_field(self, field_base: Sequence[float] | np.ndarray) -> None:
        """The scanner field (T, base frame); a new one re-solves the target.

        A new field also builds the inverse's cold-start seeds and loads the dynamic model's
        kernels (shaping, observe_motion), so that the first target does not wait for them.
        """
        b = self.model.field_vector(field_base)
        if self._field is not None and np.array_equal(b, self._field):
            return
        self._field = b
        if self.observer is not None:
            self.observer.set_field(b, self._sent)
        if self.shaping is not None:
            self.shaping.prepare(b)
        self.planner.inverse.prepare(b)
        if self._target is not None and not self.recovery.active:
            self._work = _Work.INVERSE
        self.history.forget_solutions()  # predicted in the old field

    def set_target(
        self, position: Sequence[float] | np.ndarray, direction: Sequence[float] | np.ndarray | None, t: float
    ) -> None:
        """A new target (m, base frame; optional tip axis) from time ``t`` (s); ``ValueError`` if invalid."""
        self._target, self._direction = self.planner.inverse.check_target(position, direction)
        if self.calibration is not None:
            self.calibration.close()  # the last target's settled images: one sample
            if not self.recovery.active and (model := self.calibration.refit()) is not None:
                self._use_model(model)
        self.settling.new_target(t)
        self.recovery.new_target()
        self.planner.new_target()
        if not self.recovery.active:  # a recovery first ends at rest
            self._work = _Work.INVERSE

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
        covariance = None
        if config.use_covariance and measurement.covariance is not None:
            covariance = np.asarray(measurement.covariance, dtype=float)
            if not _is_covariance(covariance):
                return self._verdict("not finite", f"measured tip covariance {covariance.tolist()} at {stamp} s "
                                     "is not a finite symmetric positive semidefinite 3x3 matrix")  # fmt: skip
        self.settling.count(stamp)
        age = now - stamp
        if age > config.stale_after:
            return self._verdict("stale", f"measured tip {age:.3f} s old (stale_after {config.stale_after:g} s)")
        if stamp <= self._measured_stamp:
            return self._verdict("out of order", f"measured tip of {stamp:.3f} s is not newer than the last one used")
        if self._field is None:
            return self._verdict("no field", "no magnetic field yet: no prediction to compare with")
        command = self.history.at(stamp)
        predicted = self.history.prediction(command, self._field, self.planner.solution)
        if predicted is None:
            return self._verdict("no prediction", "the model did not converge for the currents at the image time")
        motion = self._motion(stamp, command, predicted)
        if motion > config.settle_motion:
            # The catheter swings after such a move: the image shows the way, not the equilibrium.
            swing = self._predicted_swing(stamp)
            self._measured, self._measured_stamp, self._accepted_at = p, stamp, float(now)
            if self._target is not None:
                self.settling.add(self._target - p, stamp, covariance, swing)
            return self._verdict(
                "moving", f"taken while the commands moved the model's tip by {motion * 1e3:.2f} mm within "
                f"settle_wait = {config.settle_wait:g} s: for the status only, no correction"
            )  # fmt: skip
        moving = None if self.observer is None else self.observer.tip_at(stamp)
        expected = predicted.tip_position if moving is None else moving  # the model's tip at the image time
        innovation = p - (expected + self.filter.offset)
        jump = float(np.linalg.norm(innovation))
        at_rest = not np.any(command.currents) and not np.any(self._sent)
        if jump > config.max_jump:
            # (open loop only reports: it commands the model's currents)
            if self.recovery.on_jump(jump, at_rest) and config.feedback:
                self._start_recovery(
                    f"{self.recovery.jumps} measured tips in a row farther than max_jump from the prediction"
                )
            return self._verdict(
                "jump", f"measured tip {jump * 1e3:.2f} mm from the prediction (max_jump {config.max_jump * 1e3:g} mm)"
            )
        if self.recovery.on_agreement(at_rest):
            self._end_recovery()
        if config.feedback and not self.recovery.active:
            # (An image taken on the way to rest shows the other equilibrium: nothing to learn from it.)
            solution = self.planner.solution
            destination = predicted.tip_position if solution is None else solution.tip_position
            if self._update_filter(innovation, predicted.tip_position, destination, covariance):
                # No model error is that large: the catheter sits on another equilibrium.
                self._start_recovery(f"the model error estimate reached max_offset = {config.max_offset * 1e3:g} mm")
            elif self._target is not None:
                self._work = max(self._work, _Work.CORRECTION)
        swing = self._predicted_swing(stamp)
        self._measured, self._measured_stamp, self._accepted_at = p, stamp, float(now)
        if self._target is not None:
            self.settling.add(self._target - p, stamp, covariance, swing)
            if self.calibration is not None and self.settling.settled and not self.recovery.active:
                self.calibration.add(command.currents, self._field, p, covariance)
            elif self.calibration is not None:
                self.calibration.discard()
        return self._verdict("accepted", "used")

    def _use_model(self, model: DeflectionModel) -> None:
        """Use ``model`` (the online calibration's) from now on: the inverse, the predictions and
        the dynamic model. The model error estimate moves by what the model changed at the commands
        in force, so that the tip it predicts there, with the estimate, stays where it was."""
        field = self._field
        if field is not None:
            in_force = self.history.at(math.inf)
            old = self.history.prediction(in_force, field, self.planner.solution)
            new = model.solve(in_force.currents, field, initial=old, enforce_limits=False)
            if old is not None and new.converged:
                self.filter.rebase(old.tip_position - new.tip_position)
        self.model = model
        self.planner.use_inverse(self.planner.inverse.with_model(model), field)
        self.history.use_model(model)
        if self.dynamics is not None:
            self.dynamics = self.dynamics.with_model(model)
            if self.shaping is not None:
                self.shaping.source = self.dynamics
            if self.damping is not None:
                self.damping.use_source(self.dynamics)
            if self.observer is not None:
                self.observer.dynamics = self.dynamics
                if field is not None:
                    self.observer.set_field(field, self._sent)  # at rest under the commands in force

    def _predicted_swing(self, stamp: float) -> float | None:
        """m: the largest distance of the model's moving tip from the equilibrium of the commands in
        force, sampled every :data:`SWING_SAMPLE` s back from ``stamp`` (s) to the last measurement
        used (at most ``stale_after`` before, not before the target); ``None`` with ``settle_swing``
        off; inf where it is not known (the motion not covered, an equilibrium that does not solve)."""
        if self.config.settle_swing <= 0.0 or self.observer is None or self._field is None:
            return None
        start = max(self._measured_stamp, stamp - self.config.stale_after, self.settling.target_time)
        largest = 0.0
        for t in stamp - SWING_SAMPLE * np.arange(math.floor((stamp - start) / SWING_SAMPLE + 1e-9) + 1):
            moving = self.observer.tip_at(t)
            equilibrium = self.history.prediction(self.history.at(t), self._field, self.planner.solution)
            if moving is None or equilibrium is None:
                return math.inf
            largest = max(largest, float(np.linalg.norm(moving - equilibrium.tip_position)))
        return largest

    def _update_filter(
        self, innovation: np.ndarray, predicted: np.ndarray, destination: np.ndarray, covariance: np.ndarray | None
    ) -> bool:
        """The filter's update: weighted per direction by ``covariance`` with ``use_covariance``
        (``tracking_noise^2 I`` for a measurement without one), isotropic otherwise."""
        if not self.config.use_covariance:
            return self.filter.update(innovation, predicted, destination)
        if covariance is None:
            covariance = self.config.tracking_noise**2 * np.eye(3)
        return self.filter.update_weighted(innovation, predicted, destination, covariance)

    def _motion(self, stamp: float, command: Command, predicted: Solution) -> float:
        """m: how far the model's tip moved between the commands in force ``settle_wait`` before
        ``stamp`` (s) and at it (``command``, its equilibrium ``predicted``); 0 when ``settle_wait``
        is 0, inf when the earlier one does not solve."""
        wait = self.config.settle_wait
        if wait <= 0.0:
            return 0.0
        earlier = self.history.at(stamp - wait)
        if earlier is command or np.array_equal(earlier.currents, command.currents):
            return 0.0
        before = self.history.prediction(earlier, self._field, self.planner.solution)
        if before is None:
            return math.inf
        return float(np.linalg.norm(predicted.tip_position - before.tip_position))

    def _verdict(self, kind: str, message: str) -> Verdict:
        self.counts[kind] += 1
        return Verdict(kind, message)

    # -- recovery from another equilibrium -------------------------------------------

    def _start_recovery(self, why: str) -> None:
        """The catheter is not on the model's equilibrium (``why``): back to rest (once per target)."""
        self.recovery.start(why)
        self._work = _Work.NONE
        self.filter.reset()  # what the filter learnt belongs to the other equilibrium: start afresh
        self.planner.rest()  # the next inverse is cold: the load path from rest
        if self.damping is not None:
            self.damping.stop("on the way to rest (a recovery)")

    def _end_recovery(self) -> None:
        """At rest and the model agrees: approach the target again, cold (unless given up)."""
        if self.recovery.gave_up:
            return
        self.planner.forget_result()
        if self._target is not None:
            self._work = _Work.INVERSE

    # -- stepping ------------------------------------------------------------------

    def step(self, t: float) -> np.ndarray | None:
        """Solve what changed, then move the command towards the solution at the rate limit.

        Returns the new command (A, coil order), or ``None`` when it did not change.
        """
        planner = self.planner
        if self._target is not None and self._field is not None and not self.recovery.gave_up:
            work, aim = self._work, self._aim()
            if work is _Work.INVERSE:
                self._work = _Work.NONE
                planner.solve(aim, self._field, self._direction)
                if planner.solution is not None and not planner.failure:
                    if self.shaping is not None:
                        self.shaping.design_at(planner.desired, self._field)  # the modes at the destination
                        self._on_move = True
                    if self.damping is not None:
                        self.damping.follow(planner.solution)  # on the branch the inverse found
            elif work is _Work.CORRECTION:
                self._work = _Work.NONE
                planner.correct(aim, self._field, self._direction, self._ramping())
                if self.damping is not None and planner.solution is not None:
                    self.damping.follow(planner.solution)
        command = self.limiter.step(planner.desired, t)
        if self.shaping is not None:
            unshaped = self._on_move and not self.config.shape_moves
            shaped = self.shaping.update(t, self.limiter.commanded, not unshaped)
            self._on_move = self._on_move and self.limiter.ramping(planner.desired)
            command = None if np.array_equal(shaped, self._sent) else shaped
        if self.damping is not None:
            command = self._damped(command)
        if command is not None:
            self._sent = command.copy()
        if self.observer is not None:
            self.observer.advance(t, self._sent)
        if command is None:
            return None
        reached = planner.solution is not None and not self._ramping()
        self.history.record(t, command, planner.solution if reached else None)
        self.commands += 1
        if self.limiter.at_limit:
            self.limit_hits += 1
        return command

    def _damped(self, command: np.ndarray | None) -> np.ndarray | None:
        """The command (``None``: the one in force, shaped or not) with the damping currents
        added (:mod:`.active_damping`), within the coils' limits; ``None`` if that is the one sent."""
        base = command if command is not None else (
            self.shaping.command.output if self.shaping is not None else self.limiter.commanded
        )  # fmt: skip
        rates = self.observer.angle_rates if self.observer is not None else None
        extra = None if rates is None else self.damping.currents(rates)
        damped = base if extra is None else np.clip(base + extra, -self.max_currents, self.max_currents)
        return None if np.array_equal(damped, self._sent) else damped

    def _ramping(self) -> bool:
        """Whether the command is still on its way to the desired currents (rate limit or shaper)."""
        return self.limiter.ramping(self.planner.desired) or (self.shaping is not None and self.shaping.busy)

    def _aim(self) -> np.ndarray:
        """The target the model is asked for: the target less the model error estimate (open loop: the target)."""
        return self._target - self.filter.offset if self.config.feedback else self._target

    # -- status --------------------------------------------------------------------

    def _facts(self, t: float) -> Facts:
        config, recovery = self.config, self.recovery
        return Facts(
            has_target=self._target is not None,
            failure=self.planner.failure,
            gave_up=recovery.gave_up,
            recovering=recovery.why if recovery.active else "",
            since_accepted=t - self._accepted_at,
            settled=self.settling.settled,
            out_of_reach=self.planner.out_of_reach,
            aim_error=self.planner.aim_error,
            mean_error=self.settling.mean_error,
            frames_since_target=self.settling.frames_since_target,
            feedback=config.feedback,
            stale_after=config.stale_after,
            settle_tolerance=config.settle_tolerance,
            settle_timeout_frames=config.settle_timeout_frames,
            unmeasured_sigma=self.settling.unmeasured_sigma,
            swinging=self.settling.swinging,
            predicted_swing=self.settling.predicted_swing,
            settle_swing=config.settle_swing,
        )

    def state(self, t: float) -> LoopState:
        """The loop's status at time ``t`` (s)."""
        mode, reason = decide(self._facts(t))
        measured_error = None
        if self._measured is not None and self._target is not None:
            measured_error = float(np.linalg.norm(self._target - self._measured))
        return LoopState(
            status=mode.value,
            reason=reason,
            target=None if self._target is None else self._target.copy(),
            measured_tip=None if self._measured is None else self._measured.copy(),
            measured_stamp=None if self._measured is None else self._measured_stamp,
            measured_error=measured_error,
            mean_error=self.settling.mean_error,
            frames_since_target=self.settling.frames_since_target,
            offset=self.filter.offset.copy(),
            gain=self.filter.gain,
            commanded=self._sent.copy(),
            desired=self.planner.desired.copy(),
            rate_limited=self._ramping(),
            at_limit=self.limiter.at_limit,
            inverse_status=self.planner.status,
            recoveries=self.recovery.count,
            counts=dict(self.counts),
            shaping="" if self.shaping is None else self.shaping.message,
            damping="" if self.damping is None else self.damping.message,
            calibration="" if self.calibration is None else self.calibration.message,
        )

    @property
    def last_result(self) -> InverseResult | None:
        """The last full inverse's result (for the aim)."""
        return self.planner.result

    @property
    def commanded(self) -> np.ndarray:
        """The last command returned (A): shaped, if shaping."""
        return self._sent.copy()
