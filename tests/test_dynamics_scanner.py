"""The simulated scanner with the catheter's dynamics (ScannerConfig.dynamics), and
without them exactly as the quasi-static simulator was."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from magcath_ros.control import ScannerConfig, ScannerSim
from magcath_ros.model import DeflectionModel, load_catheter

ROOT = Path(__file__).resolve().parents[1]
FIELD = (-3.0, 0.0, 0.0)
STEP = np.array([0.0, 0.0, 0.0, 0.15, 0.0, 0.0])


@pytest.fixture(scope="module")
def as_built() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), segments=27)


def _run(model: DeflectionModel, config: ScannerConfig, until: float = 3.0) -> tuple[ScannerSim, list]:
    sim = ScannerSim(model, config)
    sim.command(STEP, 0.05)
    frames = []
    for k in range(1, round(until / 0.01) + 1):
        frames += sim.advance(k * 0.01)
    return sim, frames


def test_without_dynamics_each_image_is_the_warm_started_equilibrium_bit_for_bit(as_built) -> None:
    config = ScannerConfig(seed=3)
    assert not config.dynamics  # the core's default: existing callers keep the quasi-static simulator
    sim, frames = _run(as_built, config, until=1.5)
    assert sim.moving is None and sim.true_tips() == []
    last = as_built.solve(np.zeros(6), FIELD)
    for frame in frames:
        expected = as_built.solve(frame.currents, FIELD, initial=last)
        last = expected
        assert frame.converged and np.array_equal(frame.true_positions, expected.positions)
        assert np.array_equal(frame.true_tip, expected.tip_position)


def test_with_dynamics_the_catheter_swings_past_its_equilibrium_and_settles(as_built) -> None:
    config = ScannerConfig(seed=3, dynamics=True)
    sim, frames = _run(as_built, config, until=6.0)
    assert all(f.converged for f in frames) and sim.moving.failed_steps == 0
    goal = as_built.solve(STEP, FIELD).tip_position
    rest = as_built.solve(np.zeros(6), FIELD).tip_position
    x = np.array([f.true_tip[0] for f in frames])
    travel = goal[0] - rest[0]
    assert abs(travel) > 0.01
    overshoot = (x - goal[0]) / travel
    assert overshoot.max() > 0.05  # it swings past the equilibrium, which the quasi-static simulator never does
    assert abs(x[-1] - goal[0]) < 0.1 * abs(travel)  # and comes back towards it as the water damps it
    samples = sim.true_tips()
    times = np.array([t for t, _ in samples])
    assert np.diff(times) == pytest.approx(0.02)  # true_tip_rate, 50 Hz
    assert set(np.round([f.image_time for f in frames], 9)) <= set(np.round(times, 9))  # image times on the grid


def test_an_image_averages_the_moving_shape_over_its_acquisition_time(as_built) -> None:
    config = ScannerConfig(seed=3, dynamics=True)
    _, instant = _run(as_built, config, until=1.0)
    blurred = dataclasses.replace(config, acquisition_time=0.1)
    _, averaged = _run(as_built, blurred, until=1.0)
    sim = ScannerSim(as_built, blurred)
    sim.command(STEP, 0.05)
    sim.advance(0.4)
    history = [s.tip for j, s in sim.moving._history if 0.3 - 1e-9 <= sim.moving.time_of(j) <= 0.4 + 1e-9]
    assert len(history) == 11
    at = next(f for f in averaged if abs(f.image_time - 0.4) < 1e-9)
    assert at.true_tip == pytest.approx(np.mean(history, axis=0), abs=1e-12)
    still = next(f for f in instant if abs(f.image_time - 0.4) < 1e-9)
    assert np.abs(at.true_tip - still.true_tip).max() > 1e-4  # the swing blurs the image
