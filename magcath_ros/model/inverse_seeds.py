"""Cold starts for the inverse: forward solutions spread over the current box.

A cold inverse near the straight catheter starts badly: there only the axial
coils move the tip to first order. So the inverse keeps cold forward
solutions at zero currents and at a low-discrepancy sample of the current box
(a Halton sequence with its digits permuted, seeded, which breaks the
correlation of the plain sequence between the larger prime bases), built once
per field, and starts from the one whose tip is nearest the target. A seed is a
cold solve, the same ramp from zero that the verification of a cold inverse is,
so a start near the target on the same branch.
"""

from __future__ import annotations

import numpy as np

from magcath_ros.model.solver import DeflectionModel, Solution

_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53)


def low_discrepancy(count: int, dimension: int, seed: int = 0) -> np.ndarray:
    """Points 1..count of the digit-permuted Halton sequence in [0, 1)^dimension, (count, dimension).

    Coordinate j is the radical inverse of k in the j-th prime base b, with the
    digits 1..b-1 permuted at random (0 stays 0, so no point leaves [0, 1)).
    """
    if dimension > len(_PRIMES):
        raise ValueError(f"at most {len(_PRIMES)} dimensions (coils), got {dimension}")
    rng = np.random.default_rng(seed)
    k = np.arange(1, count + 1)
    out = np.zeros((count, dimension))
    for j, base in enumerate(_PRIMES[:dimension]):
        permutation = np.concatenate([[0], rng.permutation(np.arange(1, base))])
        rest, weight = k.copy(), 1.0 / base
        while np.any(rest > 0):
            out[:, j] += weight * permutation[rest % base]
            rest //= base
            weight /= base
    return out


class SeedBank:
    """``count`` seeds plus zero currents, for one field at a time."""

    def __init__(self, model: DeflectionModel, count: int) -> None:
        self.model = model
        self.count = count
        self._field: np.ndarray | None = None
        self._seeds: list[Solution] = []
        self._tips = np.empty((0, 3))  # m, the seeds' tips, one row each
        self._currents = np.empty((0, len(model.coil_names)))  # A

    def solutions(self, field: np.ndarray) -> list[Solution]:
        """The stable, converged cold solutions for ``field`` (T), built on first need."""
        if self._field is not None and np.array_equal(self._field, field):
            return self._seeds
        n = len(self.model.coil_names)
        sample = low_discrepancy(self.count, n)
        currents = np.vstack([np.zeros(n), (2.0 * sample - 1.0) * self.model.max_currents])
        seeds = []
        for c in currents:
            solution = self.model.solve(c, field)
            if solution.converged and solution.stable:
                seeds.append(solution)
        self._field, self._seeds = np.array(field, dtype=float), seeds
        self._tips = np.array([seed.tip_position for seed in seeds]).reshape(-1, 3)
        self._currents = np.array([seed.currents for seed in seeds]).reshape(-1, n)
        return seeds

    def ranked(self, target: np.ndarray, field: np.ndarray, reference: np.ndarray) -> list[Solution]:
        """The seeds, nearest ``target`` (m) first; a current distance of 0.1 A from
        ``reference`` counts as 2 mm."""
        if self.count == 0:
            return []
        seeds = self.solutions(field)
        score = np.sum((self._tips - target) ** 2, axis=1) + 0.02**2 * np.sum((self._currents - reference) ** 2, axis=1)
        return [seeds[k] for k in np.argsort(score, kind="stable")]
