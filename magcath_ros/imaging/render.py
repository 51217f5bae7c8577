"""The image model: a gradient-echo magnitude image of the catheter in water (issue 20).

SI units, base frame. One voxel of a :class:`~magcath_ros.imaging.slices.Slice` is the box
pixel spacing x slice thickness around its pixel's centre; its signal is

    S = | mean over the voxel of rho exp(i gamma dB TE) |                 (dephasing)

plus Rician noise: the magnitude of S + n_re + i n_im, n ~ N(0, 1 / SNR) (the water's
noise-free signal is 1, so SNR is the water's signal over the noise of each channel).

* **Proton density** ``rho``: 1 in water (the bath fills the field of view); 0 within the
  tube's outer radius of the centreline (the wall, and the lumen, which carries the coil
  wires), and 0 within the winding's radius along a coil set (the copper and epoxy; the
  radius of the set's axial coil's turn, ``sqrt(area / pi)``, 2.23 mm on the prototype).
  The tube ends in a round cap at the tip; above the clamp nothing is drawn (the clamp
  and the shaft above it are left out).
* **The field perturbation** along B0's direction b^ of each coil's moment m = N I A
  along its axis (eq. (1)-(2) of the paper): the dipole field's component along b^,

      dB = mu0 / (4 pi r^3) (3 (m . r^)(b^ . r^) - m . b^),

  with r from the dipole to the point. A coil set's moment is spread evenly over
  ``dipoles_per_set`` dipoles at the middles of equal parts of its winding (``length``
  in the catheter YAML, ending at ``position``), each oriented with the catheter's frame
  there: a uniformly wound solenoid's outer field is that of a line of dipoles along it,
  and one dipole at the winding's middle would misplace the field within a winding's
  length of the coil, where the void's edge lies. A point set (``length`` 0) is one
  dipole at its position.
* **Partial volume and dephasing** are integrated over each voxel: it is cut into
  ``fine_samples`` sub-boxes (rows x columns x through the slice) where the catheter or a
  steep phase is (within the tube's reach of the voxel, or where the phase changes by
  more than ``refine_phase`` rad across the voxel), into one box elsewhere; in each box
  rho is taken at its centre and the phase as linear about its centre (the dipole
  field's gradient, analytic), whose mean over a box is exactly
  ``exp(i phi) prod_k sinc(g . e_k / 2)`` (e_k the box's edges). So a far voxel costs
  one evaluation and a void's inside tends to zero instead of to the random phasors of
  point samples.

Left out: flow, motion during the acquisition, B0 inhomogeneity and susceptibility of
the tube and the water, gradient nonlinearity, the off-resonance shift of the signal
along the readout (the void's displacement), T1/T2* weighting, and the real windings'
geometry (the dipole line stands in for them).

ASSUMPTIONS (the paper's images do not state them): TE 5 ms, SNR 20 (:data:`ECHO_TIME`,
:data:`SNR`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from magcath_ros.imaging.slices import DEFAULT_SHAPE, Slice
from magcath_ros.model import DeflectionModel, Solution

GAMMA = 2.6752218744e8  # rad / (s T), the proton's gyromagnetic ratio
MU0_OVER_4PI = 1e-7  # T m / A
ECHO_TIME = 5e-3  # s, ASSUMPTION
SNR = 20.0  # water signal / noise per channel, ASSUMPTION
DIPOLES_PER_SET = 8
FINE_SAMPLES = (4, 4, 6)  # sub-boxes of a refined voxel: rows, columns, through the slice
REFINE_PHASE = 0.5  # rad across a voxel beyond which it is refined
PHASE_STEP = 1.5  # rad of phase change along an axis per sub-box in a void


@dataclass(frozen=True)
class Scene:
    """What an image shows (SI units, base frame): the catheter's centreline
    (``centreline`` (K+1, 3) m, clamp to tip) with, per segment, the radius within which
    rho = 0 (``radii`` (K,) m); the coils' dipoles (``dipole_positions`` (M, 3) m,
    ``dipole_moments`` (M, 3) A m^2); B0 (``field``, T); the echo time (s) and the SNR
    (``math.inf``: no noise)."""

    centreline: np.ndarray
    radii: np.ndarray
    dipole_positions: np.ndarray
    dipole_moments: np.ndarray
    field: np.ndarray
    echo_time: float = ECHO_TIME
    snr: float = SNR

    def __post_init__(self) -> None:
        if not (math.isfinite(self.echo_time) and self.echo_time > 0.0):
            raise ValueError(f"echo_time must be > 0 s, got {self.echo_time!r}")
        if not (self.snr > 0.0):
            raise ValueError(f"snr must be > 0 (inf: no noise), got {self.snr!r}")
        b = np.asarray(self.field, dtype=float)
        if b.shape != (3,) or not np.all(np.isfinite(b)) or np.linalg.norm(b) == 0.0:
            raise ValueError(f"field must be a finite non-zero 3-vector (T), got {self.field!r}")


def scene_from_solution(
    model: DeflectionModel,
    solution: Solution,
    echo_time: float = ECHO_TIME,
    snr: float = SNR,
    dipoles_per_set: int = DIPOLES_PER_SET,
    set_offsets: Sequence[float] | None = None,
) -> Scene:
    """The scene of one equilibrium ``solution`` of ``model`` (the as-built catheter in
    the simulator): its shape, and the coils' moments from the currents and field the
    solution was solved with (the currents delivered at the acquisition instant).
    ``set_offsets`` (m, one per coil set) moves each set's winding along the centreline
    in the image only (the tracker's guess of where a hand-placed set sits)."""
    return scene_from_pose(
        model, solution.positions, solution.rotations, solution.currents, solution.field, echo_time, snr,
        dipoles_per_set, set_offsets,
    )  # fmt: skip


def scene_from_pose(
    model: DeflectionModel,
    positions: np.ndarray,
    rotations: np.ndarray,
    currents: Sequence[float] | np.ndarray,
    field: Sequence[float] | np.ndarray,
    echo_time: float = ECHO_TIME,
    snr: float = SNR,
    dipoles_per_set: int = DIPOLES_PER_SET,
    set_offsets: Sequence[float] | None = None,
) -> Scene:
    """The scene of ``model``'s catheter in any shape, e.g. the moving catheter's at an
    instant (:class:`~magcath_ros.model.dynamics.DynamicState`): segment ends
    ``positions`` (N+1, 3) m and frames ``rotations`` (N+1, 3, 3) R_base_node, under
    ``currents`` (A, coil order) in ``field`` (T, base frame); the rest as
    :func:`scene_from_solution`."""
    if dipoles_per_set < 1:
        raise ValueError(f"dipoles_per_set must be >= 1, got {dipoles_per_set!r}")
    catheter = model.catheter
    arcs = np.asarray(model.arc_lengths, dtype=float)
    positions = np.asarray(positions, dtype=float)
    rotations = np.asarray(rotations, dtype=float)
    if positions.shape != (len(arcs), 3) or rotations.shape != (len(arcs), 3, 3):
        n = len(arcs)
        raise ValueError(f"positions {positions.shape}, rotations {rotations.shape}: expected ({n}, 3), ({n}, 3, 3)")
    tube_radius = catheter.tube.outer_diameter / 2.0
    mids = 0.5 * (arcs[:-1] + arcs[1:])
    radii = np.full(len(mids), tube_radius)
    dipole_positions, dipole_moments = [], []
    currents = np.asarray(currents, dtype=float)
    index = 0
    offsets = np.zeros(len(catheter.coil_sets)) if set_offsets is None else np.asarray(set_offsets, dtype=float)
    for coil_set, offset in zip(catheter.coil_sets, offsets, strict=True):
        count = len(coil_set.coils)
        set_currents = currents[index : index + count]
        index += count
        winding = _winding_radius(coil_set.coils)
        inside = (mids >= coil_set.start + offset - 1e-12) & (mids <= coil_set.position + offset + 1e-12)
        radii[inside] = np.maximum(radii[inside], winding)
        local = sum(c.moment_per_ampere * i for c, i in zip(coil_set.coils, set_currents, strict=True))
        parts = dipoles_per_set if coil_set.length > 0.0 else 1
        at = coil_set.start + offset + (np.arange(parts) + 0.5) * coil_set.length / parts
        p, R_base_local = _frames_at(arcs, positions, rotations, at)
        dipole_positions.append(p)
        dipole_moments.append(R_base_local @ (np.asarray(local, dtype=float) / parts))
    return Scene(
        centreline=positions.copy(),
        radii=radii,
        dipole_positions=np.concatenate(dipole_positions).reshape(-1, 3),
        dipole_moments=np.concatenate(dipole_moments).reshape(-1, 3),
        field=np.asarray(field, dtype=float).copy(),
        echo_time=float(echo_time),
        snr=float(snr),
    )


def _winding_radius(coils) -> float:
    """The radius of a set's axial coil's turn (the coil whose axis is nearest local z)."""
    axial = max(coils, key=lambda c: abs(float(np.asarray(c.axis)[2])))
    return math.sqrt(axial.area / math.pi)


def _frames_at(arcs: np.ndarray, positions: np.ndarray, rotations: np.ndarray, s: np.ndarray):
    """The centreline points (K, 3) and frames (K, 3, 3) at arc lengths ``s`` (linear
    between nodes, each frame made orthonormal again)."""
    k = np.clip(np.searchsorted(arcs, s) - 1, 0, len(arcs) - 2)
    w = ((s - arcs[k]) / (arcs[k + 1] - arcs[k]))[:, None]
    p = (1.0 - w) * positions[k] + w * positions[k + 1]
    u, _, vt = np.linalg.svd((1.0 - w[..., None]) * rotations[k] + w[..., None] * rotations[k + 1])
    return p, u @ vt


def render(
    plane: Slice,
    shape: tuple[int, int] = DEFAULT_SHAPE,
    scene: Scene | None = None,
    rng: np.random.Generator | None = None,
    *,
    fine_samples: tuple[int, int, int] = FINE_SAMPLES,
    refine_phase: float = REFINE_PHASE,
    phase_step: float = PHASE_STEP,
) -> np.ndarray:
    """The magnitude image (float32, rows x columns, water = 1) of ``scene`` in ``plane``,
    with Rician noise from ``rng`` at the scene's SNR (none when ``snr`` is inf or
    ``rng`` is None). See the module docstring for the model."""
    if scene is None:
        raise ValueError("render needs a scene (scene_from_solution)")
    rows, columns = int(shape[0]), int(shape[1])
    if rows < 1 or columns < 1:
        raise ValueError(f"shape must be two positive integers, got {shape!r}")
    clean = signal(
        plane, (rows, columns), scene, fine_samples=fine_samples, refine_phase=refine_phase, phase_step=phase_step
    )
    if rng is None or not math.isfinite(scene.snr):
        return clean.astype(np.float32)
    sigma = 1.0 / scene.snr
    noise = rng.normal(0.0, sigma, size=(2, rows, columns))
    return np.hypot(clean + noise[0], noise[1]).astype(np.float32)


def signal(
    plane: Slice,
    shape: tuple[int, int],
    scene: Scene,
    *,
    fine_samples: tuple[int, int, int] = FINE_SAMPLES,
    refine_phase: float = REFINE_PHASE,
    phase_step: float = PHASE_STEP,
) -> np.ndarray:
    """The noise-free magnitude (float64, rows x columns) of ``scene`` in ``plane``."""
    rows, columns = shape
    centres = plane.pixel_to_base(*np.meshgrid(np.arange(rows), np.arange(columns), indexing="ij")).reshape(-1, 3)
    axes = plane.axes
    extents = np.array([plane.pixel_spacing[0], plane.pixel_spacing[1], plane.thickness])
    field = np.asarray(scene.field, dtype=float)
    b_hat = field / np.linalg.norm(field)
    phase_per_tesla = GAMMA * scene.echo_time
    centreline = np.ascontiguousarray(scene.centreline, dtype=float)
    radii = np.ascontiguousarray(scene.radii, dtype=float)
    dipoles = np.ascontiguousarray(scene.dipole_positions, dtype=float)
    moments = np.ascontiguousarray(scene.dipole_moments, dtype=float) * MU0_OVER_4PI * phase_per_tesla
    half_diagonal = 0.5 * float(np.linalg.norm(extents))
    reach = float(radii.max()) + half_diagonal if len(radii) else 0.0
    segment = np.linalg.norm(np.diff(centreline, axis=0), axis=1)
    window = math.ceil(reach / max(float(segment.min()), 1e-6)) + 1 if len(segment) else 0
    nearest = np.full(len(centres), -1, dtype=np.int64)
    distance = np.full(len(centres), np.inf)
    origin = np.asarray(plane.origin, dtype=float)
    spacing = np.asarray(plane.pixel_spacing, dtype=float)
    _near_tube(centres, origin, axes, spacing, rows, columns, centreline, reach, nearest, distance)
    out = np.empty(len(centres))
    _voxels(
        centres, axes, extents, np.asarray(fine_samples, dtype=np.int64), centreline, radii,
        dipoles, moments, b_hat, window, float(refine_phase), float(phase_step), nearest, out,
    )  # fmt: skip
    return out.reshape(rows, columns)


@njit(cache=True)
def _phase_and_gradient(p, dipoles, moments, b_hat, gradient):
    """The phase gamma dB TE at ``p`` of the dipoles (``moments`` already times
    mu0 / (4 pi) gamma TE) and its gradient (rad/m) into ``gradient``."""
    phase = 0.0
    gradient[0] = 0.0
    gradient[1] = 0.0
    gradient[2] = 0.0
    for j in range(dipoles.shape[0]):
        rx = p[0] - dipoles[j, 0]
        ry = p[1] - dipoles[j, 1]
        rz = p[2] - dipoles[j, 2]
        r2 = rx * rx + ry * ry + rz * rz
        if r2 < 1e-14:
            continue
        inv2 = 1.0 / r2
        inv3 = inv2 / math.sqrt(r2)
        inv5 = inv3 * inv2
        mx, my, mz = moments[j, 0], moments[j, 1], moments[j, 2]
        mr = mx * rx + my * ry + mz * rz
        br = b_hat[0] * rx + b_hat[1] * ry + b_hat[2] * rz
        mb = mx * b_hat[0] + my * b_hat[1] + mz * b_hat[2]
        phase += 3.0 * mr * br * inv5 - mb * inv3
        # grad of 3 (m.r)(b.r) / r^5 - (m.b) / r^3
        c_r = -15.0 * mr * br * inv5 * inv2 + 3.0 * mb * inv5
        gradient[0] += 3.0 * (br * mx + mr * b_hat[0]) * inv5 + c_r * rx
        gradient[1] += 3.0 * (br * my + mr * b_hat[1]) * inv5 + c_r * ry
        gradient[2] += 3.0 * (br * mz + mr * b_hat[2]) * inv5 + c_r * rz
    return phase


@njit(cache=True)
def _sinc(x):
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


@njit(cache=True)
def _nearest_segment(p, centreline, radii, first, last, direction):
    """(distance to the centreline minus the segment's radius, segment index) over
    segments ``first`` to ``last`` - 1 (+inf without segments); the unit vector from the
    centreline to ``p`` into ``direction``."""
    best = np.inf
    best_k = -1
    for k in range(first, last):
        ax = centreline[k, 0]
        ay = centreline[k, 1]
        az = centreline[k, 2]
        dx = centreline[k + 1, 0] - ax
        dy = centreline[k + 1, 1] - ay
        dz = centreline[k + 1, 2] - az
        px = p[0] - ax
        py = p[1] - ay
        pz = p[2] - az
        length2 = dx * dx + dy * dy + dz * dz
        t = 0.0
        if length2 > 0.0:
            t = min(1.0, max(0.0, (px * dx + py * dy + pz * dz) / length2))
        ex = px - t * dx
        ey = py - t * dy
        ez = pz - t * dz
        e = math.sqrt(ex * ex + ey * ey + ez * ez)
        d = e - radii[k]
        if d < best:
            best = d
            best_k = k
            if e > 0.0:
                direction[0] = ex / e
                direction[1] = ey / e
                direction[2] = ez / e
    return best, best_k


@njit(cache=True)
def _near_tube(centres, origin, axes, spacing, rows, columns, centreline, reach, nearest, distance):
    """For each voxel within ``reach`` (m) of the centreline: its distance to it and the
    nearest segment (``nearest`` stays -1 elsewhere). Each segment visits only the
    pixels of its bounding box in the slice."""
    p = np.empty(3)
    zero = np.zeros(centreline.shape[0])  # radius 0 for every segment (no bounds checks in numba)
    direction = np.zeros(3)
    for k in range(centreline.shape[0] - 1):
        lo_r = np.inf
        hi_r = -np.inf
        lo_c = np.inf
        hi_c = -np.inf
        off = np.inf
        for end in range(2):
            d0 = centreline[k + end, 0] - origin[0]
            d1 = centreline[k + end, 1] - origin[1]
            d2 = centreline[k + end, 2] - origin[2]
            r = (d0 * axes[0, 0] + d1 * axes[0, 1] + d2 * axes[0, 2]) / spacing[0]
            c = (d0 * axes[1, 0] + d1 * axes[1, 1] + d2 * axes[1, 2]) / spacing[1]
            n = abs(d0 * axes[2, 0] + d1 * axes[2, 1] + d2 * axes[2, 2])
            lo_r = min(lo_r, r)
            hi_r = max(hi_r, r)
            lo_c = min(lo_c, c)
            hi_c = max(hi_c, c)
            off = min(off, n)
        if off > reach:
            continue
        r0 = max(0, int(lo_r - reach / spacing[0]))
        r1 = min(rows - 1, int(hi_r + reach / spacing[0]) + 1)
        c0 = max(0, int(lo_c - reach / spacing[1]))
        c1 = min(columns - 1, int(hi_c + reach / spacing[1]) + 1)
        for i in range(r0, r1 + 1):
            for j in range(c0, c1 + 1):
                v = i * columns + j
                for a in range(3):
                    p[a] = centres[v, a]
                d, _ = _nearest_segment(p, centreline, zero, k, k + 1, direction)
                if d < reach and d < distance[v]:
                    distance[v] = d
                    nearest[v] = k


@njit(cache=True)
def _voxels(
    centres, axes, extents, fine, centreline, radii, dipoles, moments, b_hat, window, refine, step, nearest, out
):
    """Each voxel's signal: one linear-phase box where rho = 1 and the phase is gentle;
    sub-boxes elsewhere, ``fine`` per axis near the tube, and per axis as many as the
    phase's change across the voxel along it needs (one per ``step`` rad) up to ``fine``
    in a void."""
    n_segments = centreline.shape[0] - 1
    gradient = np.empty(3)
    spreads = np.empty(3)
    counts = np.empty(3, dtype=np.int64)
    p = np.empty(3)
    direction = np.zeros(3)
    for v in range(centres.shape[0]):
        c = centres[v]
        _phase_and_gradient(c, dipoles, moments, b_hat, gradient)
        spread = 0.0
        for a in range(3):
            g = gradient[0] * axes[a, 0] + gradient[1] * axes[a, 1] + gradient[2] * axes[a, 2]
            spreads[a] = abs(g) * extents[a]
            spread += spreads[a]
        near_tube = nearest[v] >= 0
        if not near_tube and spread <= refine:
            # One box: rho = 1, the phase linear over it.
            s = 1.0
            for a in range(3):
                s *= _sinc(0.5 * spreads[a])
            out[v] = abs(s)
            continue
        first = 0
        last = 0
        for a in range(3):
            if near_tube:
                counts[a] = fine[a]
            else:
                counts[a] = min(fine[a], 1 + int(spreads[a] / step))
        if near_tube:
            first = max(0, nearest[v] - window)
            last = min(n_segments, nearest[v] + window + 1)
        re = 0.0
        im = 0.0
        for i in range(counts[0]):
            u = ((i + 0.5) / counts[0] - 0.5) * extents[0]
            for j in range(counts[1]):
                w = ((j + 0.5) / counts[1] - 0.5) * extents[1]
                for k in range(counts[2]):
                    t = ((k + 0.5) / counts[2] - 0.5) * extents[2]
                    for a in range(3):
                        p[a] = c[a] + u * axes[0, a] + w * axes[1, a] + t * axes[2, a]
                    rho = 1.0
                    if near_tube:
                        gap, _ = _nearest_segment(p, centreline, radii, first, last, direction)
                        # The box's share of water beyond the tube's surface, as if the
                        # surface were a plane there: a ramp as wide as the box's extent
                        # along the surface's normal (root sum of squares of its edges').
                        width2 = 0.0
                        for a in range(3):
                            edge = (
                                (direction[0] * axes[a, 0] + direction[1] * axes[a, 1] + direction[2] * axes[a, 2])
                                * extents[a]
                                / counts[a]
                            )
                            width2 += edge * edge
                        rho = min(1.0, max(0.0, 0.5 + gap / max(math.sqrt(width2), 1e-12)))
                        if rho == 0.0:
                            continue
                    phase = _phase_and_gradient(p, dipoles, moments, b_hat, gradient)
                    s = 1.0
                    for a in range(3):
                        g = gradient[0] * axes[a, 0] + gradient[1] * axes[a, 1] + gradient[2] * axes[a, 2]
                        s *= _sinc(0.5 * g * extents[a] / counts[a])
                    re += rho * s * math.cos(phase)
                    im += rho * s * math.sin(phase)
        out[v] = math.sqrt(re * re + im * im) / (counts[0] * counts[1] * counts[2])
