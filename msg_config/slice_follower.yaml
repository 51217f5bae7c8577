# Parameters of the slice follower (magcath slice-follower --ros-args --params-file msg_config/slice_follower.yaml):
# the scanner's slices moved through each new target, and to the model's tip when the images lose the catheter
# (magcath_ros/nodes/slice_follower.py; docs/imaging_loop.md).
# These are the defaults the node declares; every parameter is read-only (restart to change it).
slice_follower:
  ros__parameters:
    base_frame: catheter_base                         # frame of the clamp: targets must be in it
    tolerance: 1.0e-4                                 # m: a target this close to every plane asks for no change
    lost_after: 1.0                                   # s without a tracked tip before the slices go through the model's tip (0: never)
    target_topic: catheter/target_tip                 # input geometry_msgs/PoseStamped: the target tip, m
    max_target_age: 10.0                              # s: a latched target stamped longer before it arrives is refused
    measured_tip_topic: catheter/measured_tip         # input geometry_msgs/PoseStamped: the tracked tip, m
    predicted_tip_topic: catheter/tip                 # input geometry_msgs/PoseStamped: the model's tip for the currents the coils carry, m
    slice_plan_topic: mri/slice_plan                  # input std_msgs/String (latched): the scanner's slice plan, JSON
    slice_plan_request_topic: mri/slice_plan_request  # output std_msgs/String: the plan through the target, JSON
    diagnostics_topic: diagnostics                    # output diagnostic_msgs/DiagnosticArray: each change of plan and why
    qos_depth: 10                                     # keep-last depth of the target input and the request output
    warn_throttle_period: 1.0                         # s between two warnings of one kind
