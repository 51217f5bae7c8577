"""What the tracker finds in one magnitude image: the water's level and noise, the coils'
signal voids and the dark tube's pixels (no model). Lengths are in m, converted to the
image's pixels, so that a finer or coarser image finds the same things.

* **Level and noise**: the water's signal is the image's median (the catheter covers a
  few per cent of the field of view); the noise sigma is 1.4826 times the median absolute
  deviation from it. The image is read as a deficit ``1 - image / level`` (water 0,
  void and tube near 1), so that the scanner's intensity scale does not matter.
* **Voids**: connected regions (8-neighbours) where the deficit smoothed over
  ``void_smoothing`` (a Gaussian's sigma) exceeds ``void_threshold``, of at least
  ``min_void_area``: deeper and wider than the tube's line can be.
* **Tube pixels**: outside the voids (grown by ``void_margin``), the pixels where
  the deficit smoothed over ``tube_smoothing`` exceeds the larger of
  ``tube_threshold`` and ``tube_sigmas`` times that smoothed image's noise; each with its
  smoothed deficit as its weight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

MAD_TO_SIGMA = 1.4826  # sigma of a normal per median absolute deviation


@dataclass(frozen=True)
class FeatureSettings:
    """How features are found (m, m^2, or deficit units: 0 water, 1 no signal). The
    defaults are 1.5, 10, 2 and 0.7 pixels of the paper's 2.19 mm."""

    void_smoothing: float = 3.3e-3  # m, Gaussian sigma
    void_threshold: float = 0.7
    min_void_area: float = 48e-6  # m^2
    void_margin: float = 4.4e-3  # m
    tube_smoothing: float = 1.5e-3  # m, Gaussian sigma
    tube_threshold: float = 0.15
    tube_sigmas: float = 5.0
    min_snr: float = 3.0  # below it the image holds no water signal to track against

    def __post_init__(self) -> None:
        for name in (
            "void_smoothing", "void_threshold", "min_void_area", "tube_smoothing", "tube_threshold", "tube_sigmas",
            "min_snr",
        ):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if not (math.isfinite(self.void_margin) and self.void_margin >= 0.0):
            raise ValueError(f"void_margin must be >= 0 m, got {self.void_margin!r}")


@dataclass(frozen=True)
class Void:
    """One void: its deficit-weighted centroid (fractional row, column), its area (px)
    and its pixels (a boolean mask of the image's shape)."""

    centroid: tuple[float, float]
    area: int
    mask: np.ndarray


@dataclass(frozen=True)
class ImageFeatures:
    """The features of one image (see the module docstring). ``snr`` is the water's level
    over the noise; ``tube`` is (rows, columns, weights) of the tube pixels."""

    level: float
    noise: float  # in deficit units (the noise over the water's level)
    deficit: np.ndarray
    voids: tuple[Void, ...]
    tube: tuple[np.ndarray, np.ndarray, np.ndarray]

    @property
    def snr(self) -> float:
        return 1.0 / self.noise if self.noise > 0.0 else math.inf


def water_level_and_noise(image: np.ndarray) -> tuple[float, float]:
    """The water's level (the median) and the noise sigma (1.4826 MAD), in image units."""
    flat = np.asarray(image, dtype=np.float64).ravel()
    level = float(np.median(flat))
    return level, MAD_TO_SIGMA * float(np.median(np.abs(flat - level)))


def find_features(image: np.ndarray, settings: FeatureSettings, pixel_spacing: tuple[float, float]) -> ImageFeatures:
    """The level, noise, voids and tube pixels of ``image`` (rows x columns) of
    ``pixel_spacing`` (m: row, column)."""
    level, sigma = water_level_and_noise(image)
    if not level > 0.0:
        return ImageFeatures(level, math.inf, np.zeros_like(image, dtype=np.float64), (), _no_tube())
    deficit = 1.0 - np.asarray(image, dtype=np.float64) / level
    noise = sigma / level
    spacing = np.asarray(pixel_spacing, dtype=float)
    pixel_area = float(spacing[0] * spacing[1])
    smooth = ndimage.gaussian_filter(deficit, tuple(settings.void_smoothing / spacing), mode="nearest")
    labels, count = ndimage.label(smooth > settings.void_threshold, structure=np.ones((3, 3)))
    voids = []
    if count:
        areas = np.bincount(labels.ravel(), minlength=count + 1)
        rows, columns = np.indices(deficit.shape)
        weight = np.clip(deficit, 0.0, None)
        for index in np.nonzero(areas * pixel_area >= settings.min_void_area)[0]:
            if index == 0:
                continue
            mask = labels == index
            w = weight[mask]
            total = float(w.sum())
            if total <= 0.0:
                continue
            centroid = (float((rows[mask] * w).sum() / total), float((columns[mask] * w).sum() / total))
            voids.append(Void(centroid, int(areas[index]), mask))
    tube_sigma = settings.tube_smoothing / spacing
    tube_image = ndimage.gaussian_filter(deficit, tuple(tube_sigma), mode="nearest")
    # A 2-D Gaussian of sigmas (s_r, s_c) pixels leaves white noise 1 / (2 sqrt(pi s_r s_c)) of its sigma.
    tube_noise = noise / (2.0 * math.sqrt(math.pi * tube_sigma[0] * tube_sigma[1]))
    threshold = max(settings.tube_threshold, settings.tube_sigmas * tube_noise)
    candidates = tube_image > threshold
    if voids:
        hidden = np.zeros_like(candidates)
        for v in voids:
            hidden |= v.mask
        margin = round(settings.void_margin / float(spacing.min()))
        if margin:
            hidden = ndimage.binary_dilation(hidden, iterations=margin)
        candidates &= ~hidden
    rows, columns = np.nonzero(candidates)
    weights = np.clip(tube_image[rows, columns], 0.0, 1.0)
    return ImageFeatures(level, noise, deficit, tuple(voids), (rows, columns, weights))


def _no_tube() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
