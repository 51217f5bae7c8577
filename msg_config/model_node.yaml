# Parameters of the model node (magcath model-node --ros-args --params-file msg_config/model_node.yaml).
# These are the defaults the node declares; every parameter is read-only (restart to change it).
catheter_model:
  ros__parameters:
    catheter_file: ""              # catheter YAML; "" = the installed share/magcath_ros/msg_config/prototype.yaml
    segments: 27                   # N
    scheme: midpoint               # midpoint (second order) or paper (the published scheme)
    base_frame: catheter_base      # frame of the clamp: outputs use it, the field must be given in it
    currents_topic: coil_currents  # sensor_msgs/JointState, name = coil, effort = A
    field_topic: magnetic_field    # sensor_msgs/MagneticField, T
    path_topic: catheter/path      # nav_msgs/Path (built only while subscribed)
    tip_topic: catheter/tip        # geometry_msgs/PoseStamped
    markers_topic: catheter/markers # visualization_msgs/MarkerArray for RViz/Foxglove (built only while subscribed)
    diagnostics_topic: diagnostics # diagnostic_msgs/DiagnosticArray
    qos_depth: 10                  # keep-last depth of the inputs and diagnostics (shapes: latched, depth 1)
    rtol: 1.0e-10                  # solver residual tolerance, relative to the largest moment
    max_iterations: 200            # Newton iterations per solve
    current_tolerance: 1.0e-6      # A: currents this close to the last solve's reuse its result (<0: never)
    field_tolerance: 1.0e-6        # T: the same for the field
    warn_throttle_period: 1.0      # s between two warnings of one kind of rejected input
