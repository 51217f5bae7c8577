"""The package's node names, in one place (a leaf module).

A node's name is how the graph, its parameter file (``<name>: ros__parameters``), its
log lines and the supervisor's ``allowed_commanders`` know it.
"""

from __future__ import annotations

MODEL_NODE = "catheter_model"
INVERSE_NODE = "catheter_inverse"
FEEDBACK_NODE = "catheter_feedback"
SCANNER_SIM_NODE = "catheter_scanner_sim"
TRACKER_NODE = "catheter_tracker"
SLICE_FOLLOWER_NODE = "slice_follower"
SUPERVISOR_NODE = "coil_supervisor"
RECORDER_NODE = "magcath_recorder"
REPLAY_NODE = "magcath_replay"
TARGETS_NODE = "magcath_targets"
STOP_NODE = "magcath_stop"
RESET_NODE = "magcath_reset"
IGTL_NODE = "catheter_igtl"
FOXGLOVE_NODE = "magcath_foxglove"

#: The nodes whose requests the supervisor takes by default: the commanders of the stack.
COMMANDERS = (INVERSE_NODE, FEEDBACK_NODE)
