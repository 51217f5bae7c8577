# Parameters of the inverse node (magcath inverse-node --ros-args --params-file msg_config/inverse_node.yaml).
# These are the defaults the node declares; every parameter is read-only (restart to change it).
catheter_inverse:
  ros__parameters:
    catheter_file: ""                           # catheter YAML; "" = the installed share/magcath_ros/msg_config/prototype.yaml
    segments: 27                                # N
    scheme: midpoint                            # midpoint (second order) or paper (the published scheme)
    max_temperature_rise: 2.0                   # K: plan within the currents each coil can hold for ever within it (the supervisor's budget); 0: the coils' limits
    base_frame: catheter_base                   # frame of the clamp: targets and the field must be given in it
    target_topic: catheter/target_tip           # geometry_msgs/PoseStamped, m
    max_target_age: 10.0                        # s: a latched target stamped longer before it arrives is refused
    field_topic: magnetic_field                 # sensor_msgs/MagneticField, T
    command_topic: coil_currents_request        # sensor_msgs/JointState, name = coil, effort = A (latched), to the supervisor
    command_refresh_period: 0.1                 # s between two re-sends of the held command, stamped now (0: never)
    reached_topic: catheter/target_tip_reached  # geometry_msgs/PoseStamped: the tip the command gives (latched)
    markers_topic: catheter/target_markers      # visualization_msgs/MarkerArray: target and reached tip by status
    diagnostics_topic: diagnostics              # diagnostic_msgs/DiagnosticArray
    qos_depth: 10                               # keep-last depth of the inputs and diagnostics
    use_target_orientation: false               # true: the target pose's z axis is the target tip axis
    direction_weight: 0.01                      # m/rad: tip axis error against position error
    tolerance: 1.0e-5                           # m: position error at which a target counts as reached
    direction_tolerance: 1.0e-3                 # rad: the same for the tip axis
    max_iterations: 60                          # damped least squares steps per target
    max_current_step: 0.0                       # A: largest change of any current per command (0: off)
    publish_closest: false                      # true: command the nearest reachable tip for an unreachable target
    solve_period: 0.01                          # s: timer that solves the newest pending target
    rtol: 1.0e-10                               # forward solver residual tolerance, relative to the largest moment
    model_max_iterations: 200                   # Newton iterations per forward solve
    warn_throttle_period: 1.0                   # s between two warnings of one kind (rejected input, out of reach)
