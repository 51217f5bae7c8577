"""The damped least squares inverse (Liu et al. 2017) against the forward model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter

FIELD = (-3.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def model() -> DeflectionModel:
    return DeflectionModel(load_catheter("msg_config/prototype.yaml"), segments=27)


@pytest.fixture(scope="module")
def inverse(model: DeflectionModel) -> InverseSolver:
    return InverseSolver(model)


def _within_limits(model: DeflectionModel, currents: np.ndarray) -> bool:
    return bool(np.all(np.abs(currents) <= model.max_currents))


def test_round_trip_random_currents(model: DeflectionModel, inverse: InverseSolver) -> None:
    """Issue 4: tips of 200 random currents (cold forward solves) are reached by a
    cold inverse within 0.1 mm, as checked by an independent cold forward solve
    of the returned currents, for >= 99%; currents always within limits."""
    rng = np.random.default_rng(4)
    ok, failures = 0, []
    for k in range(200):
        truth = model.solve(rng.uniform(-1.0, 1.0, 6) * model.max_currents, FIELD)
        assert truth.converged
        inverse.reset()  # cold: verified by a cold solve, as the target was made
        result = inverse.solve(truth.tip_position, FIELD)
        currents = result.current_vector
        assert _within_limits(model, currents), (k, currents)
        check = model.solve(currents, FIELD)
        error = np.linalg.norm(check.tip_position - truth.tip_position) if check.converged else np.inf
        if result.status == "reached" and error <= 1e-4:
            ok += 1
            np.testing.assert_allclose(result.tip_position, check.tip_position, atol=1e-9)
        else:
            failures.append((k, result.status, result.reason, error))
    assert ok >= 198, failures


def test_reported_tip_is_forward_solve_from_start(model: DeflectionModel, inverse: InverseSolver) -> None:
    """The reported tip is model.solve(currents, initial=start): cold, then from the warm state."""
    inverse.reset()
    cold = inverse.solve((0.03, 0.01, 0.15), FIELD)
    check = model.solve(cold.currents, FIELD)
    np.testing.assert_allclose(cold.tip_position, check.tip_position, atol=1e-9)
    np.testing.assert_allclose(cold.tip_rotation, check.tip_rotation, atol=1e-9)
    assert cold.solution is not None and cold.solution.converged
    assert inverse.last_solution is cold.solution
    warm = inverse.solve((0.032, 0.012, 0.149), FIELD)
    assert warm.status == "reached", warm.reason
    check = model.solve(warm.currents, FIELD, initial=cold.solution)
    np.testing.assert_allclose(warm.tip_position, check.tip_position, atol=1e-9)


def test_unreachable_target_gives_closest(model: DeflectionModel, inverse: InverseSolver) -> None:
    inverse.reset()
    result = inverse.solve((0.2, 0.0, 0.05), FIELD)  # beyond the catheter's length
    assert result.status == "closest", result.reason
    assert "out of reach" in result.reason
    currents = result.current_vector
    assert _within_limits(model, currents)
    check = model.solve(currents, FIELD)
    np.testing.assert_allclose(result.tip_position, check.tip_position, atol=1e-8)
    assert result.position_error == pytest.approx(np.linalg.norm(check.tip_position - (0.2, 0.0, 0.05)), rel=1e-9)
    assert result.position_error > 0.05


def test_out_of_reach_stops_by_the_reach_bound(model: DeflectionModel, inverse: InverseSolver) -> None:
    """After a full search puts a target out of reach (every descent stopped at a closest tip,
    so the verdict counts everywhere), a target moved 1-3 mm towards the closest tip is as far
    from it as the verdict allows: its warm start alone answers, in no iteration, status
    closest, and a search with every start comes no nearer than reach_slack. A target moved
    sideways is left to the seeds, and the closest tip itself, on the edge of the workspace,
    is reached."""
    inverse.reset()
    far = np.array([0.0, 0.0, 0.2])  # straight ahead, beyond the catheter's length
    first = inverse.solve(far, FIELD)
    assert first.status == "closest" and "seeds were not tried" not in first.reason, first.reason
    assert [d.start for d in first.descents] == ["seed"] * inverse.max_starts  # cold: the seeds only
    assert sum(d.iterations for d in first.descents) == first.iterations
    # Each descent's verified distance; the answer is the nearest. None reached, so each has
    # the gain its linearisation still predicted (none: it stopped as stationary).
    assert min(d.position_error for d in first.descents) == first.position_error
    assert all(d.predicted_gain is not None and 0.0 <= d.predicted_gain < 1e-4 for d in first.descents)
    (verdict,) = inverse.verdicts
    assert verdict.distance == first.position_error and verdict.radius == np.inf
    closest_tip = first.tip_position.copy()
    towards = (closest_tip - far) / np.linalg.norm(closest_tip - far)
    every_start = InverseSolver(model, reach_verdicts=0)
    for k in (1, 2, 3):
        near = far + k * 1e-3 * towards
        start = inverse.last_solution
        result = inverse.solve(near, FIELD)
        assert result.status == "closest", result.reason
        assert "seeds were not tried" in result.reason, result.reason
        assert [d.start for d in result.descents] == ["own"], result.descents
        assert result.iterations <= 2, result.descents
        check = model.solve(result.current_vector, FIELD, initial=start)
        np.testing.assert_allclose(result.tip_position, check.tip_position, atol=1e-9)
        assert result.position_error == pytest.approx(np.linalg.norm(check.tip_position - near), rel=1e-9)
        assert result.position_error >= np.linalg.norm(near) - model.catheter.tube.length
        every_start.last_solution = start
        full = every_start.solve(near, FIELD)
        assert full.status == "closest" and len(full.descents) == every_start.max_starts, full
        assert full.iterations > result.iterations and full.forward_solves > result.forward_solves
        assert result.position_error - full.position_error <= inverse.reach_slack
    sideways = inverse.solve(far + np.array([0.0, 1e-3, 0.0]), FIELD)
    assert sideways.status == "closest" and "seeds were not tried" not in sideways.reason, sideways.reason
    assert len(sideways.descents) == inverse.max_starts
    reached = inverse.solve(closest_tip, FIELD)
    assert reached.status == "reached", reached.reason
    assert reached.descents[-1].reason == "within tolerance" and reached.descents[-1].predicted_gain is None
    inverse.reset()
    assert inverse.verdicts == ()


def test_held_target_is_not_searched_again(model: DeflectionModel, inverse: InverseSolver) -> None:
    """A search whose descents ran out of iterations gives a verdict for its own target only:
    the same target solved again from its answer skips the seeds, one 1 mm away does not."""
    inverse.reset()
    far = np.array([0.2, 0.0, 0.05])
    first = inverse.solve(far, FIELD)
    assert first.status == "closest" and "iteration limit" in first.reason, first.reason
    (verdict,) = inverse.verdicts
    assert verdict.radius == inverse.tolerance
    start = inverse.last_solution
    again = inverse.solve(far, FIELD)
    assert again.status == "closest" and "seeds were not tried" in again.reason, again.reason
    # One descent, from the held answer, ended by a stopping rule within one start's share.
    (descent,) = again.descents
    assert descent.start == "own" and "iteration limit" not in descent.reason, descent
    assert again.iterations <= inverse.max_iterations // inverse.max_starts < first.iterations
    assert again.position_error <= first.position_error  # the warm start is the first answer
    check = model.solve(again.current_vector, FIELD, initial=start)
    assert again.position_error == pytest.approx(np.linalg.norm(check.tip_position - far), rel=1e-9)
    moved = inverse.solve(far + np.array([0.0, 1e-3, 0.0]), FIELD)
    assert moved.status == "closest" and "seeds were not tried" not in moved.reason, moved.reason
    inverse.reset()


def test_reachable_target_near_the_edge_is_still_reached(model: DeflectionModel, inverse: InverseSolver) -> None:
    """A target 8 mm beyond the tip of both axial coils at their limits (the catheter bent
    furthest in this field) is out of reach and leaves a verdict; the reachable targets between
    it and that tip are reached after it, as a full search reaches them, and so is the
    closest tip it reported."""
    straight = model.solve(np.zeros(6), FIELD).tip_position
    edge = model.solve({"distal_axial": 0.2, "proximal_axial": 0.2}, FIELD).tip_position
    outward = (edge - straight) / np.linalg.norm(edge - straight)
    inverse.reset()
    beyond = inverse.solve(edge + 8e-3 * outward, FIELD)
    assert beyond.status == "closest", beyond.reason
    assert len(inverse.verdicts) == 1
    closest_tip = beyond.tip_position.copy()
    for back in (5e-3, 4e-3, 2e-3, 0.0):
        start = inverse.last_solution
        result = inverse.solve(edge + back * outward, FIELD)
        assert result.status == "reached", (back, result.reason)
        check = model.solve(result.current_vector, FIELD, initial=start)
        assert np.linalg.norm(check.tip_position - (edge + back * outward)) <= inverse.tolerance
    inverse.reset()
    inverse.solve(edge + 8e-3 * outward, FIELD)
    assert inverse.verdicts
    assert inverse.solve(closest_tip, FIELD).status == "reached"


def test_smooth_trajectory_no_branch_jumps(model: DeflectionModel, inverse: InverseSolver) -> None:
    """Along a smooth target path (~0.4 mm steps), warm-started with initial = the
    previous currents, the currents change smoothly: no jump to another branch."""
    base = model.solve({"distal_axial": 0.08, "proximal_axial": 0.03, "distal_side_y": 0.05}, FIELD).tip_position
    inverse.reset()
    previous = None
    steps = []
    for t in np.linspace(0.0, 2.0 * np.pi, 60):
        # A circle on the inner side of the bent catheter (towards less bending):
        # the outer side leaves the workspace within the current limits.
        target = base + np.array([0.004 - 0.004 * np.cos(t), 0.004 * np.sin(t), 0.0])
        result = inverse.solve(target, FIELD, initial=previous)
        assert result.status == "reached", (t, result.reason)
        if previous is not None:
            steps.append(float(np.max(np.abs(result.current_vector - previous))))
        previous = result.current_vector
    steps_a = np.array(steps)
    # ~0.42 mm per step: a few mA, never a jump to another branch.
    assert steps_a.max() <= 0.02, steps_a.max()
    assert steps_a.max() <= 6.0 * np.median(steps_a) + 2e-3, (steps_a.max(), np.median(steps_a))


def test_warm_start_is_cheap(model: DeflectionModel, inverse: InverseSolver) -> None:
    target = model.solve({"distal_axial": -0.1, "distal_side_y": 0.1}, FIELD).tip_position
    inverse.solve(target, FIELD)
    result = inverse.solve(target - np.array([0.0, 0.0, 1e-3]), FIELD)
    assert result.status == "reached"
    assert result.forward_solves <= 8, result


def test_apply_moves_the_warm_state(model: DeflectionModel, inverse: InverseSolver) -> None:
    inverse.reset()
    sol = inverse.apply({"distal_axial": 0.05}, FIELD)
    assert sol.converged and inverse.last_solution is sol
    with pytest.raises(ValueError, match="exceeds its limit"):
        inverse.apply({"distal_axial": 0.5}, FIELD)
    assert inverse.last_solution is sol


def test_a_solve_without_commit_keeps_the_warm_state_until_committed(
    model: DeflectionModel, inverse: InverseSolver
) -> None:
    """The inverse owns its warm state: a caller that may not command a result solves
    without committing and commits the result it commands."""
    inverse.reset()
    held = inverse.apply({"distal_axial": 0.05}, FIELD)
    target = model.solve({"distal_axial": 0.15, "proximal_axial": -0.1}, FIELD).tip_position
    result = inverse.solve(target, FIELD, commit=False)
    assert result.status == "reached" and inverse.last_solution is held
    committed = inverse.solve(target, FIELD)
    assert inverse.last_solution is committed.solution
    inverse.last_solution = held
    inverse.commit(result)
    assert inverse.last_solution is result.solution


class _FailingModel(DeflectionModel):
    """A model whose every loaded solve fails (to exercise the failed status)."""

    def solve(self, currents, field, initial=None, enforce_limits=True):  # type: ignore[override]
        sol = super().solve(currents, field, initial=initial, enforce_limits=enforce_limits)
        if np.any(np.asarray(sol.currents) != 0.0):
            return dataclasses.replace(sol, converged=False, message="forced failure")
        return sol


def test_failed_result_carries_no_nan() -> None:
    failing = _FailingModel(load_catheter("msg_config/prototype.yaml"), segments=9)
    inverse = InverseSolver(failing, seeds=4)
    result = inverse.solve((0.02, 0.01, 0.15), FIELD)
    assert result.status in ("failed", "closest"), result
    assert np.all(np.isfinite(result.current_vector)) and np.all(np.isfinite(result.tip_position))
    assert np.all(np.isfinite(result.tip_rotation)) and np.isfinite(result.position_error)
    assert _within_limits(failing, result.current_vector)
    assert result.reason
    inverse.reset()
    failing_all = _FailingModel(load_catheter("msg_config/prototype.yaml"), segments=9)
    inverse = InverseSolver(failing_all, seeds=0)
    result = inverse.solve((0.02, 0.01, 0.15), FIELD, initial={"distal_axial": 0.1})
    assert result.status == "failed" and "did not converge" in result.reason
    np.testing.assert_allclose(result.current_vector, 0.0)
    assert np.all(np.isfinite(result.tip_position)) and result.solution is None


def test_initial_is_reference(model: DeflectionModel, inverse: InverseSolver) -> None:
    target = model.solve({"distal_axial": -0.1, "proximal_axial": 0.05}, FIELD).tip_position
    reference = {"distal_axial": -0.1, "proximal_axial": 0.05}
    result = inverse.solve(target, FIELD, initial=reference)
    assert result.status == "reached"
    assert result.iterations == 0  # the reference already reaches the target
    np.testing.assert_allclose(result.current_vector, model.currents_vector(reference), atol=1e-12)


def test_target_direction(model: DeflectionModel, inverse: InverseSolver) -> None:
    truth = model.solve({"distal_axial": -0.1, "proximal_axial": 0.1, "distal_side_y": 0.05}, FIELD)
    result = inverse.solve(truth.tip_position, FIELD, target_direction=truth.tip_rotation[:, 2])
    assert result.status == "reached", result.reason
    assert result.direction_error is not None and result.direction_error <= 1e-3


def test_stability_is_the_determinant_sign(model: DeflectionModel) -> None:
    """The inverse rejects iterates with Solution.stable False: the sign of det J of the unloaded catheter."""
    sol = model.solve({"distal_axial": 0.1, "proximal_side_x": 0.1}, FIELD)
    unloaded = model.solve(np.zeros(6), FIELD)
    sign = np.sign(np.linalg.det(model.state_of(unloaded).jacobian().dense()))
    assert sol.stable == (np.sign(np.linalg.det(model.state_of(sol).jacobian().dense())) == sign)


@pytest.mark.parametrize(
    ("target", "kwargs", "match"),
    [
        ((0.0, 0.0, 0.0), {}, "behind the clamp"),
        ((0.01, 0.0, -0.05), {}, "behind the clamp"),
        ((np.nan, 0.0, 0.1), {}, "finite"),
        ((0.0, np.inf, 0.1), {}, "finite"),
        ((0.0, 0.1), {}, "shape"),
        ((0.0, 0.0, 0.1), {"field": (1.0, 0.0)}, "field"),
        ((0.0, 0.0, 0.1), {"field": (np.nan, 0.0, 0.0)}, "finite"),
        ((0.0, 0.0, 0.1), {"target_direction": (0.0, 0.0, 0.0)}, "non-zero"),
        ((0.0, 0.0, 0.1), {"target_direction": (0.0, np.nan, 1.0)}, "finite"),
        ((0.0, 0.0, 0.1), {"initial": {"nope": 0.1}}, "unknown coil"),
        ((0.0, 0.0, 0.1), {"initial": {"distal_axial": 0.5}}, "exceeds its limit"),
    ],
)
def test_bad_input_raises(inverse: InverseSolver, target, kwargs, match) -> None:
    kwargs = dict(kwargs)
    field = kwargs.pop("field", FIELD)
    with pytest.raises(ValueError, match=match):
        inverse.solve(target, field, **kwargs)


def test_bad_settings_raise(model: DeflectionModel) -> None:
    with pytest.raises(ValueError, match="tolerance"):
        InverseSolver(model, tolerance=0.0)
    with pytest.raises(ValueError, match="max_iterations"):
        InverseSolver(model, max_iterations=0)
    for slack in (-1e-4, np.nan):
        with pytest.raises(ValueError, match="reach_slack"):
            InverseSolver(model, reach_slack=slack)
