"""Zero-vibration input shaping of the current commands (Singer and Seering 1990).

A lightly damped mode of natural frequency ``f`` (Hz) and damping ratio ``zeta`` rings
after a step of its input. A shaper is a short train of positive impulses, amplitudes
summing to 1, whose convolution with the command cancels that ringing: the responses to
its impulses cancel at the mode (Singer and Seering 1990, "Preshaping command inputs to
reduce system vibration"). With ``w_d = 2 pi f sqrt(1 - zeta^2)`` the damped frequency,
its half period ``T = pi / w_d`` and ``K = exp(-zeta pi / sqrt(1 - zeta^2))``:

* **ZV**: amplitudes ``[1, K] / (1 + K)`` at ``[0, T]``: zero residual vibration at the
  design frequency, and a residual that grows linearly with the frequency error;
* **ZVD**: amplitudes ``[1, 2K, K^2] / (1 + K)^2`` at ``[0, T, 2T]``: also a zero
  derivative with respect to the frequency, so the residual grows with the error squared
  (at +/-20 % of an undamped mode it is ``cos^2(0.6 pi / 2) = 10 %`` against ZV's
  ``|cos(0.6 pi / 2)| = 31 %``), for one half period more of delay.

:func:`residual_vibration` is the paper's percentage vibration ``V(w, zeta)``: the residual
amplitude of a mode after the shaped step, relative to that of an unshaped step applied at
the shaper's last impulse.

**Where it sits in the loop.** :class:`ShapedCommand` shapes the command *after* the
controller's rate limiter: each change of the rate-limited command is spread over the
shaper's impulses. A sum of delayed copies with positive weights summing to 1 is a convex
combination of earlier commands, so the shaped command stays within the coils' limits and
changes no faster than ``max_current_rate`` (below the supervisor's own rate limit, which
then passes it unchanged). That holds while every change is shaped by one shaper. A change
sent whole (a move, with ``shape_moves`` off) or one shaped by a new design, while parts of
earlier changes are still to come, breaks it: the output is then the new input less the
parts still to come, which can lie beyond the input's range, by the size of those parts.
So the output is clipped to the coils' limits (``limits``): a command beyond them is not
one the amplifiers may be sent (found on the moving catheter: 0.04 mA beyond a side coil's
0.2 A, which the controller's own model then refused). The amplifiers' first-order lag is linear and in series, so it
does not undo the cancellation (convolutions commute); only the delay of applying an
impulse at the controller's next tick remains (at most one control period, 10 ms, against
a period of about a second). Each change is shaped with the shaper in force when it was made, so a new design
(a new target: another mode) takes effect without a jump. No ROS; SI units.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np


class ShaperKind(enum.Enum):
    """The shapers of :func:`design`; ``value`` is the name in configuration files."""

    NONE = "none"
    ZV = "zv"
    ZVD = "zvd"


@dataclass(frozen=True)
class Shaper:
    """A train of impulses: ``times`` (s, the first 0, increasing) and ``amplitudes`` (positive,
    summing to 1). The design frequency (Hz) and damping ratio are kept for the diagnostics."""

    times: tuple[float, ...]
    amplitudes: tuple[float, ...]
    frequency: float = math.nan
    damping: float = math.nan
    kind: ShaperKind = ShaperKind.NONE

    def __post_init__(self) -> None:
        times, amplitudes = np.asarray(self.times, dtype=float), np.asarray(self.amplitudes, dtype=float)
        if times.ndim != 1 or times.shape != amplitudes.shape or len(times) == 0:
            raise ValueError(f"a shaper needs as many times as amplitudes, got {self.times!r} and {self.amplitudes!r}")
        if not (np.all(np.isfinite(times)) and times[0] == 0.0 and np.all(np.diff(times) >= 0.0)):
            raise ValueError(f"a shaper's times must start at 0 and not decrease, got {self.times!r}")
        if not (np.all(amplitudes > 0.0) and abs(float(amplitudes.sum()) - 1.0) < 1e-12):
            raise ValueError(f"a shaper's amplitudes must be positive and sum to 1, got {self.amplitudes!r}")

    @property
    def duration(self) -> float:
        """s from the first impulse to the last: the delay the shaper adds to a move."""
        return self.times[-1]

    def convolve(self, other: Shaper) -> Shaper:
        """The shaper that applies both (for two modes): every pair of impulses, merged where they coincide."""
        pairs: dict[float, float] = {}
        for t1, a1 in zip(self.times, self.amplitudes, strict=True):
            for t2, a2 in zip(other.times, other.amplitudes, strict=True):
                key = round(t1 + t2, 12)
                pairs[key] = pairs.get(key, 0.0) + a1 * a2
        times = sorted(pairs)
        amplitudes = np.array([pairs[t] for t in times])
        return Shaper(tuple(times), tuple((amplitudes / amplitudes.sum()).tolist()), self.frequency, self.damping,
                      self.kind)  # fmt: skip

    def step_fraction(self, t: float | np.ndarray) -> float | np.ndarray:
        """The share of a step at time 0 that the shaped command has applied by ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        share = np.zeros_like(t)
        for ti, ai in zip(self.times, self.amplitudes, strict=True):
            share = share + ai * (t >= ti)
        return float(share) if share.ndim == 0 else share


#: The unshaped command: one impulse.
UNSHAPED = Shaper((0.0,), (1.0,))


def _check_mode(frequency: float, damping: float) -> None:
    if not (math.isfinite(frequency) and frequency > 0.0):
        raise ValueError(f"a shaper's frequency must be a positive number of Hz, got {frequency!r}")
    if not (math.isfinite(damping) and 0.0 <= damping < 1.0):
        raise ValueError(f"a shaper's damping ratio must lie in [0, 1), got {damping!r}")


def _half_period_and_k(frequency: float, damping: float) -> tuple[float, float]:
    _check_mode(frequency, damping)
    root = math.sqrt(1.0 - damping**2)
    return 0.5 / (frequency * root), math.exp(-damping * math.pi / root)


def zv(frequency: float, damping: float) -> Shaper:
    """The zero-vibration shaper for a mode of ``frequency`` (Hz) and ``damping`` ratio (module docstring)."""
    half, k = _half_period_and_k(frequency, damping)
    return Shaper((0.0, half), (1.0 / (1.0 + k), k / (1.0 + k)), frequency, damping, ShaperKind.ZV)


def zvd(frequency: float, damping: float) -> Shaper:
    """The zero-vibration-and-derivative shaper for a mode of ``frequency`` (Hz) and ``damping`` ratio."""
    half, k = _half_period_and_k(frequency, damping)
    norm = (1.0 + k) ** 2
    return Shaper((0.0, half, 2.0 * half), (1.0 / norm, 2.0 * k / norm, k * k / norm), frequency, damping,
                  ShaperKind.ZVD)  # fmt: skip


def design(kind: ShaperKind, frequencies: np.ndarray, dampings: np.ndarray) -> Shaper:
    """A shaper of ``kind`` for every mode given (frequencies in Hz, damping ratios), convolved;
    :data:`UNSHAPED` for ``ShaperKind.NONE`` or no mode. A mode damped at or beyond ``zeta = 1``
    does not ring and gets no shaper."""
    if kind is ShaperKind.NONE:
        return UNSHAPED
    make = zv if kind is ShaperKind.ZV else zvd
    shaper = UNSHAPED
    for frequency, damping in zip(np.atleast_1d(frequencies), np.atleast_1d(dampings), strict=True):
        if damping >= 1.0:
            continue
        part = make(float(frequency), max(float(damping), 0.0))
        shaper = part if shaper is UNSHAPED else shaper.convolve(part)
    return shaper


def residual_vibration(shaper: Shaper, frequency: float, damping: float) -> float:
    """Singer and Seering's ``V``: the residual amplitude of a mode of ``frequency`` (Hz) and
    ``damping`` ratio after the shaped step, relative to that of an unshaped step at the shaper's
    last impulse (1: no reduction)."""
    _check_mode(frequency, damping)
    w = 2.0 * math.pi * frequency
    wd = w * math.sqrt(1.0 - damping**2)
    times, amplitudes = np.asarray(shaper.times), np.asarray(shaper.amplitudes)
    weight = amplitudes * np.exp(damping * w * (times - times[-1]))
    return float(math.hypot(weight @ np.cos(wd * times), weight @ np.sin(wd * times)))


class ShapedCommand:
    """The shaped command (A, coil order): each change of the input is spread over the impulses of
    the shaper in force when it was made (module docstring).

    ``update(t, command)`` takes the rate-limited command at ``t`` (s) and returns the shaped one,
    within ``limits`` (A per coil, none if not given; module docstring); times must not go back.
    ``settled_since`` is the time from which the output has not changed and will not change while
    the input holds.
    """

    def __init__(self, size: int, shaper: Shaper = UNSHAPED, limits: np.ndarray | None = None) -> None:
        self.shaper = shaper
        self.limits = np.full(size, np.inf) if limits is None else np.asarray(limits, dtype=float)
        if self.limits.shape != (size,):
            raise ValueError(f"expected {size} current limits, got {self.limits.shape}")
        self._input = np.zeros(size)
        self._output = np.zeros(size)
        self._pending: list[tuple[float, np.ndarray]] = []  # (due time s, change A), in due order
        self.settled_since = -math.inf

    def update(self, t: float, command: np.ndarray) -> np.ndarray:
        """The shaped command at ``t`` (s) for the input ``command`` (A) from ``t`` on."""
        change = np.asarray(command, dtype=float) - self._input
        if np.any(change):
            self._input = np.array(command, dtype=float)
            parts = [(t + ti, ai * change) for ti, ai in zip(self.shaper.times, self.shaper.amplitudes, strict=True)]
            self._pending = sorted(self._pending + parts, key=lambda p: p[0])
        due = [p for p in self._pending if p[0] <= t + 1e-12]
        if due:
            self._pending = self._pending[len(due) :]
            self._output = self._output + sum(p[1] for p in due)
            if not self._pending:
                self._output = self._input.copy()  # exactly the input once every part is applied
        self.settled_since = math.inf if self._pending else (float(t) if due else self.settled_since)
        return self.output

    @property
    def output(self) -> np.ndarray:
        """The last shaped command (A), within the limits."""
        return np.clip(self._output, -self.limits, self.limits)

    @property
    def busy(self) -> bool:
        """Whether parts of earlier changes are still to be applied."""
        return bool(self._pending)

    @property
    def finishes(self) -> float:
        """s: when the last pending part is due (``-inf`` when none is)."""
        return self._pending[-1][0] if self._pending else -math.inf
