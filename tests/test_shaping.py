"""Input shaping (magcath_ros.control.shaping) against an analytic damped second-order plant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from magcath_ros.control.modal_shaping import ModalShaper, merged
from magcath_ros.control.shaping import (
    UNSHAPED,
    ShapedCommand,
    Shaper,
    ShaperKind,
    design,
    residual_vibration,
    zv,
    zvd,
)


def step_response(t: np.ndarray, frequency: float, damping: float) -> np.ndarray:
    """The unit step response of ``x'' + 2 zeta w x' + w^2 x = w^2 u`` (0 before t = 0)."""
    w = 2.0 * math.pi * frequency
    root = math.sqrt(1.0 - damping**2)
    wd = w * root
    x = 1.0 - np.exp(-damping * w * t) * (np.cos(wd * t) + damping / root * np.sin(wd * t))
    return np.where(t >= 0.0, x, 0.0)


def plant_residual(shaper: Shaper, frequency: float, damping: float) -> float:
    """The plant's residual amplitude after the shaped step, relative to that of an unshaped step
    at the shaper's last impulse (Singer and Seering's reference), from the response over two
    periods after the last impulse, the decay removed."""
    w = 2.0 * math.pi * frequency
    t = shaper.duration + np.linspace(0.0, 2.0 / frequency, 20001)
    impulses = zip(shaper.times, shaper.amplitudes, strict=True)
    x = sum(a * step_response(t - ti, frequency, damping) for ti, a in impulses)
    envelope = np.exp(damping * w * t)
    shaped = float(np.max(np.abs(x - 1.0) * envelope))
    unshaped = float(np.max(np.abs(step_response(t - shaper.duration, frequency, damping) - 1.0) * envelope))
    return shaped / unshaped


@pytest.mark.parametrize("make", [zv, zvd])
@pytest.mark.parametrize("damping", [0.0, 0.05, 0.3])
def test_no_residual_vibration_at_the_design_mode(make, damping: float) -> None:
    shaper = make(1.3, damping)
    assert sum(shaper.amplitudes) == pytest.approx(1.0, abs=1e-15)
    assert plant_residual(shaper, 1.3, damping) < 1e-9
    assert residual_vibration(shaper, 1.3, damping) < 1e-12
    assert plant_residual(UNSHAPED, 1.3, damping) == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize("ratio", [0.8, 1.2])
def test_undamped_frequency_error_as_the_theory_says(ratio: float) -> None:
    """Undamped, ZV leaves |cos(pi r / 2)| of the vibration, ZVD cos^2(pi r / 2), r the frequency ratio."""
    theory = abs(math.cos(0.5 * math.pi * ratio))
    assert plant_residual(zv(1.0, 0.0), ratio, 0.0) == pytest.approx(theory, rel=1e-4)
    assert plant_residual(zvd(1.0, 0.0), ratio, 0.0) == pytest.approx(theory**2, rel=1e-4)
    assert theory**2 < 0.1  # ZVD: under 10 % at +/-20 %


@pytest.mark.parametrize("ratio", [0.8, 0.9, 1.1, 1.2])
def test_zvd_is_robust_to_a_frequency_error_when_damped(ratio: float) -> None:
    """At zeta = 0.1 the plant's residual is Singer and Seering's V, and ZVD's under a third of ZV's."""
    damping = 0.1
    for make in (zv, zvd):
        shaper = make(1.3, damping)
        assert plant_residual(shaper, 1.3 * ratio, damping) == pytest.approx(
            residual_vibration(shaper, 1.3 * ratio, damping), rel=1e-4
        )
    assert residual_vibration(zvd(1.3, damping), 1.3 * ratio, damping) < 0.11
    assert (
        residual_vibration(zvd(1.3, damping), 1.3 * ratio, damping)
        < residual_vibration(zv(1.3, damping), 1.3 * ratio, damping) / 3.0
    )


def test_two_modes_convolved() -> None:
    shaper = design(ShaperKind.ZVD, np.array([1.2, 4.0]), np.array([0.1, 0.05]))
    assert len(shaper.times) == 9 and sum(shaper.amplitudes) == pytest.approx(1.0)
    assert residual_vibration(shaper, 1.2, 0.1) < 1e-12 and residual_vibration(shaper, 4.0, 0.05) < 1e-12
    assert design(ShaperKind.NONE, np.array([1.2]), np.array([0.1])) is UNSHAPED
    assert design(ShaperKind.ZV, np.array([1.2]), np.array([1.5])) is UNSHAPED  # overdamped: does not ring


def test_shaped_ramp_keeps_the_rate_and_the_limits() -> None:
    """A rate-limited ramp shaped: a convex combination of the ramp, so no faster and within the limits."""
    period, rate, limit = 0.01, 0.5, 0.2
    shaped = ShapedCommand(2, zvd(1.3, 0.05))
    target = np.array([0.2, -0.15])
    ramp = np.zeros(2)
    outputs = []
    for k in range(200):
        t = k * period
        step = target - ramp
        ramp = ramp + step * min(1.0, rate * period / max(float(np.max(np.abs(step))), 1e-300))
        outputs.append(shaped.update(t, ramp))
    outputs = np.array(outputs)
    assert np.max(np.abs(np.diff(outputs, axis=0))) <= rate * period * (1.0 + 1e-12)
    assert np.max(np.abs(outputs)) <= limit
    assert np.array_equal(outputs[-1], target) and not shaped.busy
    assert shaped.settled_since == pytest.approx(0.4 + zvd(1.3, 0.05).duration, abs=period)


def test_a_change_sent_whole_while_parts_are_pending_stays_within_the_limits() -> None:
    """A shaped change up, then a move down to the limit sent whole (``shape_moves`` off) before the
    first change's second part: the sum is the move less that part, beyond the limit; the output is
    clipped to it, and lands on the input once the part is applied."""
    limit = np.array([0.2])
    for limits, lowest in ((None, -0.25), (limit, -0.2)):
        shaped = ShapedCommand(1, zv(1.0, 0.0), limits)
        shaped.update(0.0, np.array([0.1]))  # half now, half at 0.5 s
        shaped.shaper = UNSHAPED
        low = shaped.update(0.1, np.array([-0.2]))[0]
        assert low == pytest.approx(lowest)
        assert shaped.update(0.5, np.array([-0.2]))[0] == -0.2 and not shaped.busy


def test_the_amplifiers_lag_in_series_does_not_undo_the_shaping() -> None:
    """Shaped steps through a 20 ms first-order lag into the mode, simulated exactly at 1 ms:
    the residual is still ~0 at the design mode (impulse times on the grid)."""
    damping, dt, tau = 0.1, 1e-3, 0.02
    frequency = 0.5 / (0.4 * math.sqrt(1.0 - damping**2))  # half period 0.4 s: the impulses on the grid
    w = 2.0 * math.pi * frequency
    plant = signal.StateSpace([[-1 / tau, 0, 0], [0, 0, 1], [w * w, -w * w, -2 * damping * w]],
                              [[1 / tau], [0], [0]], [[0, 1, 0]], [[0]]).to_discrete(dt, method="zoh")  # fmt: skip
    t = np.arange(0.0, 6.0, dt)

    def residual(shaper: Shaper) -> float:
        command = ShapedCommand(1, shaper)
        u = np.array([command.update(ti, np.ones(1))[0] for ti in t])
        _, y, _ = signal.dlsim(plant, u)
        after = t > shaper.duration + 1.0
        return float(np.max(np.abs(y[after, 0] - 1.0) * np.exp(damping * w * t[after])))

    unshaped = residual(UNSHAPED)
    assert residual(zv(frequency, damping)) < 1e-6 * unshaped
    assert residual(zvd(frequency, damping)) < 1e-6 * unshaped


def test_a_change_keeps_the_shaper_it_was_made_with() -> None:
    shaped = ShapedCommand(1, zv(1.0, 0.0))
    shaped.update(0.0, np.array([1.0]))
    shaped.shaper = zv(2.0, 0.0)  # a new design: only the later changes
    assert shaped.update(0.3, np.array([1.0]))[0] == pytest.approx(0.5)
    assert shaped.update(0.5, np.array([1.0]))[0] == pytest.approx(1.0) and not shaped.busy


@pytest.mark.parametrize(
    ("frequency", "damping", "word"), [(0.0, 0.1, "frequency"), (math.nan, 0.1, "frequency"), (1.0, 1.0, "damping")]
)
def test_bad_modes_name_the_field(frequency: float, damping: float, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        zv(frequency, damping)


class _Modes:
    def __init__(self, frequencies: list[float], dampings: list[float]) -> None:
        self.frequencies, self.damping_ratios = np.array(frequencies), np.array(dampings)


class _Source:
    """A mode source whose modes depend on the currents, as the catheter's do with its shape."""

    def __init__(self) -> None:
        self.calls: list[np.ndarray] = []

    def modes(self, currents: np.ndarray, field: np.ndarray, count: int = 2, shapes: bool = True) -> _Modes:
        self.calls.append(currents.copy())
        if not np.all(np.isfinite(currents)):
            raise ValueError("the equilibrium does not solve")
        f = 1.0 + float(np.sum(np.abs(currents)))
        return _Modes([f, 1.05 * f, 6.0 * f][:count], [0.05, 0.06, 0.02][:count])


def test_the_shaper_is_designed_at_the_destinations_modes() -> None:
    source = _Source()
    shaper = ModalShaper(ShaperKind.ZVD, source, 2, 3)
    shaper.design_at(np.array([0.1, 0.0]), np.zeros(3))
    # the two bending planes, 5 % apart, are shaped as one at their geometric mean; the third apart
    assert shaper.frequencies == pytest.approx([1.1 * math.sqrt(1.05), 6.6])
    assert shaper.dampings == pytest.approx([0.055, 0.02])
    assert residual_vibration(shaper.shaper, 1.1, 0.05) < 0.02 and residual_vibration(shaper.shaper, 6.6, 0.02) < 1e-9
    first = shaper.shaper
    shaper.design_at(np.array([0.2, 0.1]), np.zeros(3))  # another destination: another mode
    assert shaper.frequencies[0] == pytest.approx(1.3 * math.sqrt(1.05)) and shaper.shaper != first
    assert "zvd at" in shaper.message
    kept = shaper.shaper
    shaper.design_at(np.array([np.nan, 0.0]), np.zeros(3))
    assert shaper.shaper is kept and "failed" in shaper.message and "last design stays" in shaper.message


def test_merged_modes() -> None:
    f, z = merged(np.array([2.0, 1.0, 1.1]), np.array([0.1, 0.2, 0.4]))
    assert f == pytest.approx([math.sqrt(1.1), 2.0]) and z == pytest.approx([0.3, 0.1])
