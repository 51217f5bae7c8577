"""The command history: what the model predicts for the currents in force at an image's time.

The commands are kept with their times (s), so that an image taken ``latency`` after a
command, or during a rate-limited ramp, is compared with the model's tip for the
currents that were in force when it was taken: a Smith predictor, which takes the
latency out of the loop where the model is right. Each command's equilibrium is solved
once, warm along the commands' path. No ROS; SI units.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from magcath_ros.model import DeflectionModel, Solution


@dataclass
class Command:
    """A command in force from ``time`` (s): its currents (A) and, once solved, the model's equilibrium."""

    time: float
    currents: np.ndarray
    solution: Solution | None = None


class CommandHistory:
    """The commands of the last ``keep_for`` s (and the one in force before them), zero currents first."""

    def __init__(self, model: DeflectionModel, keep_for: float) -> None:
        self.model = model
        self.keep_for = float(keep_for)
        self._commands: deque[Command] = deque([Command(-math.inf, np.zeros(len(model.coil_names)))])

    def record(self, t: float, currents: np.ndarray, solution: Solution | None) -> None:
        """A command from ``t`` (s); ``solution`` its equilibrium when known. Drops the ones that can
        no longer have been in force for a measurement within ``keep_for``."""
        self._commands.append(Command(float(t), currents.copy(), solution))
        horizon = t - self.keep_for
        while len(self._commands) > 1 and self._commands[1].time < horizon:
            self._commands.popleft()

    def at(self, stamp: float) -> Command:
        """The command in force at ``stamp`` (s): the last one commanded before it."""
        command = self._commands[0]
        for candidate in self._commands:
            if candidate.time < stamp:
                command = candidate
        return command

    def prediction(self, command: Command, field: np.ndarray, known: Solution | None) -> Solution | None:
        """The model's equilibrium for ``command`` in ``field`` (T), solved once, warm from the latest
        solved command (or ``known``, the desired command's equilibrium, which it is if the currents
        are the same); ``None`` if the model does not converge."""
        if command.solution is None:
            same = known is not None and np.array_equal(known.currents, command.currents)
            if same and np.array_equal(known.field, field):
                command.solution = known
            if command.solution is None:
                start = next((c.solution for c in reversed(self._commands) if c.solution is not None), known)
                solution = self.model.solve(command.currents, field, initial=start)
                if not solution.converged:
                    return None
                command.solution = solution
        return command.solution

    def use_model(self, model: DeflectionModel) -> None:
        """Predict with ``model`` (an online calibration's) from now on: every equilibrium solved again."""
        self.model = model
        self.forget_solutions()

    def forget_solutions(self) -> None:
        """A new field: every equilibrium was solved in the old one."""
        for command in self._commands:
            command.solution = None
