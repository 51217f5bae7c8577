"""Newton's method and pseudo-transient relaxation on the equilibrium (20), compiled.

Both work on one load case (currents, field, dead-load scale) from given
angles, with the exact Jacobian (:mod:`magcath_ros.model.jacobian`) solved in
O(N) (:mod:`magcath_ros.model.blocksolve`). They return the angles, frames and
balance of their last iterate and the factorisation they used last, which a
warm start reuses and whose determinant sign tells stability.

What a run returns, :class:`Run`: ``factor_from`` says which factorisation is
the last one: ``NO_FACTOR``, ``GIVEN`` (the one passed in, unchanged) or
``OWN`` (the run's own, in ``factor``/``blocks``); ``sign`` is that
factorisation's determinant sign (0: singular).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from magcath_ros.model import blocksolve
from magcath_ros.model.equilibrium import Balance, Frames, Rod, evaluate, moment_scale, new_balance, new_frames
from magcath_ros.model.jacobian import D, jacobian_blocks, new_blocks

NO_FACTOR, GIVEN, OWN = 0, 1, 2
# A Newton step whose angles sum to less than this (rad) is exempt from the contraction test.
TINY_TURN = 0.02


class Run(NamedTuple):
    """The outcome of one compiled run (see the module docstring)."""

    theta: np.ndarray  # (N, 3) rad, the last iterate
    frames: Frames
    balance: Balance
    residual_norm: float  # N m, largest |residual|
    elastic_scale: float  # N m, largest |M_cut|
    converged: bool
    iterations: int
    blocks: np.ndarray  # (N, 5, 3, 3), the Jacobian of the own factorisation
    factor: np.ndarray  # (N, 3, 3, 3)
    sign: int
    factor_from: int


@njit(cache=True)
def _largest(x: np.ndarray) -> float:
    """max |x| over all entries, NaN if any entry is not finite."""
    out = 0.0
    for v in x.reshape(-1):
        if not np.isfinite(v):
            return np.nan
        out = max(out, abs(v))
    return out


@njit(cache=True)
def _axpy(x: np.ndarray, alpha: float, y: np.ndarray, out: np.ndarray) -> None:
    """out = x + alpha y (N, 3)."""
    for k in range(x.shape[0]):
        for i in range(3):
            out[k, i] = x[k, i] + alpha * y[k, i]


@njit(cache=True)
def newton(
    theta0: np.ndarray,
    rod: Rod,
    currents: np.ndarray,
    field: np.ndarray,
    scale: float,
    max_iterations: int,
    strict: bool,
    rtol: float,
    given_blocks: np.ndarray,
    given_factor: np.ndarray,
    given_sign: int,
    use_given: bool,
) -> Run:
    """Newton's method on the exact Jacobian from ``theta0``.

    A factorisation passed in (``use_given``: a warm start's or the last
    continuation step's) serves the first step as a chord step; every later
    step gets a fresh Jacobian. Each accepted step is followed by the
    simplified step with the same factorisation (Deuflhard's monotonicity
    test): it must be at most half the step taken, or too small to matter
    (``TINY_TURN``). ``strict`` (continuation): a step that fails the test or
    needs damping with a fresh Jacobian fails the run, so the path never jumps
    to another branch. Otherwise a step is damped until the residual falls.
    Converged when the largest residual is at most ``rtol`` times the larger
    of the load and the elastic moment scales.
    """
    n = len(theta0)
    frames, trial_frames = new_frames(n), new_frames(n)
    state, trial_state = new_balance(n), new_balance(n)
    theta, trial_theta = theta0.copy(), np.empty_like(theta0)
    blocks, factor = new_blocks(n), blocksolve.new_factor(n)
    step = np.empty_like(theta0)
    simplified = np.empty_like(theta0)

    norm, elastic = evaluate(theta, rod, currents, field, scale, frames, state)
    scale_moment = max(moment_scale(rod, currents, field, scale), elastic, 1e-300)
    have = use_given  # a factorisation to step with
    kept = GIVEN if use_given else NO_FACTOR
    sign = given_sign
    fresh = False
    iteration = 0
    while True:
        if not np.isfinite(norm):
            return Run(theta, frames, state, norm, elastic, False, iteration, blocks, factor, 0, NO_FACTOR)
        tolerance = rtol * max(scale_moment, elastic)
        if norm <= tolerance:
            return Run(theta, frames, state, norm, elastic, True, iteration, blocks, factor, sign, kept)
        if iteration >= max_iterations:
            return Run(theta, frames, state, norm, elastic, False, iteration, blocks, factor, sign, kept)
        if not have:
            jacobian_blocks(theta, rod, currents, field, scale, frames, state, blocks)
            sign = blocksolve.factorize(blocks, factor)
            have, fresh, kept = True, True, OWN
        step_blocks, step_factor = (blocks, factor) if kept == OWN else (given_blocks, given_factor)
        blocksolve.solve(step_blocks, step_factor, sign, state.residual, step)
        step *= -1.0
        size = _largest(step)
        alpha = 1.0
        decreased = False
        trial_norm, trial_elastic = np.nan, np.nan
        while np.isfinite(size):
            _axpy(theta, alpha, step, trial_theta)
            trial_norm, trial_elastic = evaluate(trial_theta, rod, currents, field, scale, trial_frames, trial_state)
            decreased = np.isfinite(trial_norm) and (
                trial_norm < (1.0 - 1e-4 * alpha) * norm or trial_norm <= tolerance
            )
            if decreased or not fresh or strict or alpha < 1e-6:
                break
            alpha *= 0.5
        if not (np.isfinite(size) and decreased):
            if fresh:
                return Run(theta, frames, state, norm, elastic, False, iteration + 1, blocks, factor, 0, NO_FACTOR)
            have = False  # an inherited Jacobian that does not help: refresh it
            continue
        blocksolve.solve(step_blocks, step_factor, sign, trial_state.residual, simplified)
        small = _largest(simplified)
        if strict and fresh and small > 0.5 * alpha * size and small * n > TINY_TURN:
            return Run(theta, frames, state, norm, elastic, False, iteration + 1, blocks, factor, 0, NO_FACTOR)
        iteration += 1
        theta, trial_theta = trial_theta, theta
        frames, trial_frames = trial_frames, frames
        state, trial_state = trial_state, state
        norm, elastic = trial_norm, trial_elastic
        have, fresh = False, False


@njit(cache=True)
def relax(
    theta0: np.ndarray,
    rod: Rod,
    currents: np.ndarray,
    field: np.ndarray,
    scale: float,
    max_iterations: int,
    rtol: float,
) -> Run:
    """Pseudo-transient continuation: implicit Euler steps of the flow
    ``(K/dz) d(theta)/dt = -residual``, with a time step that follows the
    residual (switched evolution relaxation: it shrinks while the residual
    grows, grows as it falls) and ends in Newton's method. Unlike plain Newton
    it follows the catheter's own motion, so after a fold or off an unstable
    equilibrium it settles on a stable equilibrium.
    """
    n = len(theta0)
    frames, trial_frames = new_frames(n), new_frames(n)
    state, trial_state = new_balance(n), new_balance(n)
    theta, trial_theta = theta0.copy(), np.empty_like(theta0)
    blocks, shifted, factor = new_blocks(n), new_blocks(n), blocksolve.new_factor(n)
    step = np.empty_like(theta0)
    norm, elastic = evaluate(theta, rod, currents, field, scale, frames, state)
    scale_moment = max(moment_scale(rod, currents, field, scale), elastic, 1e-300)
    jacobian_blocks(theta, rod, currents, field, scale, frames, state, blocks)
    # The "mass" of the flow is the elastic stiffness K/dz. 1 / time step, in its units:
    # start well above the load stiffness, so that the first steps are small steps of the flow.
    largest_mass = 0.0
    for k in range(n):
        largest_mass = max(largest_mass, np.abs(rod.stiffness[k]).max() / rod.segment_lengths[k])
    sigma = 10.0 * max(1.0, np.abs(blocks[:, D]).max() / largest_mass)
    iteration, sign, factor_from = 0, 0, NO_FACTOR
    while iteration < max_iterations:
        if norm <= rtol * max(scale_moment, elastic):
            return Run(theta, frames, state, norm, elastic, True, iteration, shifted, factor, sign, factor_from)
        shifted[:, :, :, :] = blocks
        for k in range(n):
            shifted[k, D] += sigma * rod.stiffness[k] / rod.segment_lengths[k]
        sign = blocksolve.factorize(shifted, factor)
        factor_from = OWN
        blocksolve.solve(shifted, factor, sign, state.residual, step)
        _axpy(theta, -1.0, step, trial_theta)
        trial_norm, trial_elastic = evaluate(trial_theta, rod, currents, field, scale, trial_frames, trial_state)
        iteration += 1
        if not np.isfinite(trial_norm):
            sigma *= 4.0
            continue
        ratio = trial_norm / max(norm, 1e-300)
        sigma = 0.0 if sigma < 1e-8 else sigma * min(max(ratio, 0.2), 1.0)
        theta, trial_theta = trial_theta, theta
        frames, trial_frames = trial_frames, frames
        state, trial_state = trial_state, state
        norm, elastic = trial_norm, trial_elastic
        jacobian_blocks(theta, rod, currents, field, scale, frames, state, blocks)
    return Run(theta, frames, state, norm, elastic, False, iteration, shifted, factor, sign, factor_from)
