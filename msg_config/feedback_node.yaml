# Parameters of the feedback node (magcath feedback --ros-args --params-file msg_config/feedback_node.yaml):
# the closed loop on the MRI-tracked tip (magcath_ros/nodes/feedback.py; docs/closed_loop.md).
# These are the defaults the node declares; every parameter is read-only (restart to change it).
catheter_feedback:
  ros__parameters:
    catheter_file: ""                           # catheter YAML; "" = the installed share/magcath_ros/msg_config/prototype.yaml
    segments: 27                                # N
    scheme: midpoint                            # midpoint (second order) or paper (the published scheme)
    max_temperature_rise: 2.0                   # K: plan within the currents each coil can hold for ever within it (the supervisor's budget); 0: the coils' limits
    base_frame: catheter_base                   # frame of the clamp: targets and the field must be given in it
    target_topic: catheter/target_tip           # geometry_msgs/PoseStamped, m
    max_target_age: 10.0                        # s: a latched target stamped longer before it arrives is refused
    field_topic: magnetic_field                 # sensor_msgs/MagneticField, T
    measured_tip_topic: catheter/measured_tip   # geometry_msgs/PoseStamped, m, stamped with the image time
    measured_tip_cov_topic: catheter/measured_tip_cov  # geometry_msgs/PoseWithCovarianceStamped (the tracker's), read in place of measured_tip with use_covariance
    command_topic: coil_currents_request        # sensor_msgs/JointState, name = coil, effort = A (latched), to the supervisor
    command_refresh_period: 0.1                 # s between two re-sends of the held command, stamped now (0: never)
    reached_topic: catheter/target_tip_reached  # geometry_msgs/PoseStamped: each measured tip used (latched)
    diagnostics_topic: diagnostics              # diagnostic_msgs/DiagnosticArray
    qos_depth: 10                               # keep-last depth of the inputs and diagnostics
    use_target_orientation: false               # true: the target pose's z axis is the target tip axis
    direction_weight: 0.01                      # m/rad: tip axis error against position error
    tolerance: 1.0e-5                           # m: position error at which a target counts as reached
    direction_tolerance: 1.0e-3                 # rad: the same for the tip axis
    max_iterations: 60                          # damped least squares steps per full inverse
    control_period: 0.01                        # s: timer that steps the controller
    rtol: 1.0e-10                               # forward solver residual tolerance, relative to the largest moment
    model_max_iterations: 200                   # Newton iterations per forward solve
    warn_throttle_period: 1.0                   # s between two warnings of one kind (rejected input, out of reach)
    max_current_rate: 0.5                       # A/s: the largest rate of change of any current
    stale_after: 0.5                            # s: a measured tip older than this is ignored (above the latency)
    max_jump: 0.02                              # m: a measured tip farther than this from the prediction is rejected
    resync_after: 3                             # rejected jumps in a row: back to rest to resynchronise with the model
    tracking_noise: 5.0e-4                      # m per axis: the tracking noise the filter assumes
    model_error: 3.0e-3                         # m: typical size of the model error per axis
    model_error_length: 0.06                    # m: tip motion over which the model error changes by its size
    model_error_drift: 1.0e-4                   # m per frame: drift of the model error while the tip is still
    max_gain: 0.5                               # the filter's largest gain, in (0, 1]: the stability margin
    max_offset: 0.03                            # m: the largest model error believed
    settle_tolerance: 1.0e-3                    # m: the mean measured error of a settled loop
    settle_frames: 3                            # frames averaged for "settled"
    settle_timeout_frames: 20                   # frames after a target before "not settling"
    reference_weight: 0.01                      # a correction's pull towards the target's inverse currents, of |J|
    # A catheter that swings (docs/closed_loop.md, "A catheter that swings"): off by default, the quasi-static loop.
    shaping: none                               # none, zv or zvd: shape the commands at the dynamic model's modes at each destination
    shaping_modes: 2                            # modes of the linearisation at the destination to shape
    shape_moves: true                           # false: shape only the corrections, not the ramp to a new target
    settle_wait: 0.0                            # s: an image this soon after a command moved the tip corrects nothing (0: off)
    settle_motion: 1.0e-3                       # m: the model's tip motion within settle_wait that counts as moving
    observe_motion: false                       # compare each image with the dynamic model's moving tip
    observe_step: 0.01                          # s: the moving tip's integration step, a fixed grid (the control period)
    settle_swing: 0.0                           # m: settled also needs the swing the dynamic model predicts within this (needs observe_motion; 0: off)
    damp_modes: 0                               # lowest modes damped through the currents by the dynamic model's velocities (needs observe_motion; 0: off)
    damp_ratio: 0.3                             # the damping ratio added to each of those modes
    damp_current: 0.02                          # A: the largest current the damping adds to a coil's
    calibrate_online: false                     # refit E and a rest tip force to the tips measured at rest at each new target, and use that catheter
    # The tracker's covariance (docs/imaging_loop.md): off by default, the isotropic filter on tracking_noise.
    use_covariance: false                       # read measured_tip_cov_topic and weigh each update and the settle test per direction by its covariance
