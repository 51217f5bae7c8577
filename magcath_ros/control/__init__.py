"""Closed-loop tip control, ROS-free: the simulated scanner and the feedback controller.

* :mod:`.tracking`: how the scanner's images are sampled (the tip with tracking
  noise; the centreline picked on the image plane like the sample sessions).
* :mod:`.scanner`: :class:`ScannerSim`, the catheter as built, its coil amplifiers
  and the tip tracking, steppable in simulated time and deterministic given a seed.
* :mod:`.feedback`: :class:`FeedbackController`, the model's inverse corrected by a
  filtered estimate of the model's tip error, with every safety rule of the loop; thin,
  composed of its parts: :mod:`.history` (the commands in force, a Smith predictor),
  :mod:`.model_error` (the filter), :mod:`.planner` and :mod:`.corrector` (the desired
  currents), :mod:`.rate_limit`, :mod:`.recovery`, :mod:`.settling` and :mod:`.mode`
  (the status, an enum decided in one place); for a catheter that swings (off by default)
  :mod:`.shaping` and :mod:`.modal_shaping` (ZV/ZVD input shaping at the destination's
  modes) and :mod:`.observer` (the dynamic model's moving tip for each image).
* :mod:`.loop`: the two run together offline (simulated time, no ROS), and the
  settling metrics of the benchmark.
* :mod:`.targets`: target lists (``magcath targets FILE.yaml``).

SI units (m, s, A, T), vectors in the base frame.
"""

from magcath_ros.control.feedback import FeedbackConfig, FeedbackController, LoopState, TipMeasurement, Verdict
from magcath_ros.control.scanner import Amplifiers, ScannerConfig, ScannerSim, TrackingFrame
from magcath_ros.control.targets import TargetList, TargetStep, load_targets

__all__ = [
    "Amplifiers",
    "FeedbackConfig",
    "FeedbackController",
    "LoopState",
    "ScannerConfig",
    "ScannerSim",
    "TargetList",
    "TargetStep",
    "TipMeasurement",
    "TrackingFrame",
    "Verdict",
    "load_targets",
]
