"""magcath_ros: model-based control of MRI-actuated steerable catheters.

The physics lives in :mod:`magcath_ros.model` (numpy/scipy only, no ROS);
:mod:`magcath_ros.nodes` holds the thin ROS 2 adapters and
:mod:`magcath_ros.bag` the MCAP reading and writing.
"""
