"""Active damping of the swing through the coil currents, on the controller's own moving catheter.

The images come at 5 Hz, too slow to damp a 1.3-1.9 Hz swing by measuring it; the
controller's motion observer (:mod:`.observer`) integrates its own dynamic model under the
commands it sends, at the control rate. :class:`ModalDamping` feeds that model's modal
velocities back into the currents: for the ``count`` lowest modes about the destination's
equilibrium (:meth:`~magcath_ros.model.dynamics.CatheterDynamics.modal_inputs`: eta_j'' +
omega_j^2 eta_j = h_j . di), the smallest current change di with h_j . di = -2 zeta
omega_j eta_j' adds the damping ratio ``zeta`` to each of them. Each coil's share is
clipped to +-``limit`` A. The controller adds these currents after its rate limit: they
change by at most 2 ``limit`` in one step (when the modes are found again) and by about
omega ``limit`` per second otherwise (0.24 A/s at 1.9 Hz and 20 mA), and the supervisor's
own rate limit still bounds what reaches the coils. The model is damped by the commands it
is moved by, so the loop is the model's own; the real catheter, under the same commands,
swings as much less as the model is like it: the commands are an input shaper computed on
the nonlinear model as it moves (with its drag), not on a linearisation at rest. Only the lowest modes are
fed back: the tip's velocity as a whole, fed back through the tip's Jacobian, kept large
deflections oscillating by 1-2 mm (a scratch trial). The modes are the undamped ones of
(K, M) with real frequencies; their coordinates the left eigenvectors', so that the other
modes do not enter them. No ROS; SI units.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from magcath_ros.model.dynamics import ModalInputs
from magcath_ros.model.solver import Solution


class ModeInputs(Protocol):
    """Where the modes come from (:class:`~magcath_ros.model.dynamics.CatheterDynamics`)."""

    def modal_inputs(self, solution: Solution, count: int = 2) -> ModalInputs: ...


#: m: how far the destination's tip moves (a correction) before the modes are found again about it.
#: The images' loop on the moving catheter reached 1 mm in 10 frames on 75 % of its 20 targets with the
#: modes found at each new target only, 90 % again past 1 mm, 100 % past 0.2 mm (scratch runs, not in a
#: results file; bench/results/closed_loop_images.md has the last).
REDESIGN_DISTANCE = 2e-4


class ModalDamping:
    """The currents (A) that add damping to the lowest modes (module docstring)."""

    def __init__(self, source: ModeInputs, count: int, damping_ratio: float, limit: float) -> None:
        self.source = source
        self.count = int(count)
        self.damping_ratio = float(damping_ratio)
        self.limit = float(limit)  # A per coil
        self.modes: ModalInputs | None = None
        self.designed_at: np.ndarray | None = None  # m: the tip of the last destination designed at
        self.message = "no design yet: no damping"

    def use_source(self, source: ModeInputs) -> None:
        """Take the modes from ``source`` (another model of the catheter) from the next destination on."""
        self.source = source
        self.designed_at = None

    def stop(self, why: str) -> None:
        """Damp nothing until the next destination (``why``: the reason, for the message). The
        modes are those about a destination; on the way to rest (a recovery) there is none, and
        damping currents would keep the coils from ever reaching zero."""
        self.modes = None
        self.designed_at = None
        self.message = f"{why}: no damping"

    def follow(self, destination: Solution) -> None:
        """:meth:`design_at` ``destination`` unless its tip lies within ``REDESIGN_DISTANCE`` of the
        last design's."""
        last = self.designed_at
        if last is None or float(np.linalg.norm(destination.tip_position - last)) >= REDESIGN_DISTANCE:
            self.design_at(destination)

    def design_at(self, destination: Solution) -> None:
        """Damp the modes about the equilibrium ``destination`` from now on; if they cannot be
        found, damp nothing (and say why)."""
        self.designed_at = np.array(destination.tip_position, dtype=float)
        try:
            self.modes = self.source.modal_inputs(destination, self.count)
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
            self.modes = None
            self.message = f"the modes at the destination failed ({exc}): no damping"
            return
        hertz = ", ".join(f"{w / (2.0 * np.pi):.3f} Hz" for w in self.modes.frequencies)
        self.message = f"damping ratio {self.damping_ratio:g} added at {hertz}, at most {self.limit:g} A a coil"

    def currents(self, angle_rates: np.ndarray) -> np.ndarray | None:
        """The damping currents (A) for the model's angle rates ``angle_rates`` (N, 3) rad/s;
        ``None`` without a design or for rates that are not finite (which the message says)."""
        modes = self.modes
        if modes is None:
            return None
        eta_rate = modes.projection @ np.asarray(angle_rates, dtype=float).reshape(-1)
        wanted = -2.0 * self.damping_ratio * modes.frequencies * eta_rate
        change, *_ = np.linalg.lstsq(modes.inputs, wanted, rcond=None)  # the smallest such change
        if not np.all(np.isfinite(change)):
            self.message = "the model's angle rates are not finite: no damping"
            return None
        return np.clip(change, -self.limit, self.limit)
