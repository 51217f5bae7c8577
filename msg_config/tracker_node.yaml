# Parameters of the catheter tracker (magcath tracker --ros-args --params-file msg_config/tracker_node.yaml):
# the catheter found in the MR images of mri/image (magcath_ros/nodes/tracker.py; docs/imaging.md).
# These are the defaults the node declares; every parameter is read-only (restart to change it).
catheter_tracker:
  ros__parameters:
    catheter_file: ""                                  # the tracker's model; "" = the installed share/magcath_ros/msg_config/prototype.yaml
    segments: 27                                       # N
    scheme: midpoint                                   # midpoint (second order) or paper (the published scheme)
    base_frame: catheter_base                          # frame of the clamp: the field must be given in it, outputs use it
    rtol: 1.0e-10                                      # forward solver residual tolerance, relative to the largest moment
    max_iterations: 200                                # Newton iterations per forward solve of the tracker's fit
    void_pattern: false                                # fit the voids' pixels too: one slice's tip across the plane (slower; docs/imaging.md)
    slices:                                            # the slice plan (SI, base frame); mri/slice_plan replaces a slice of the same frame_id
      - frame_id: coronal                              # the paper's slice: x-z through the clamp, centred on the reach
        origin: [-0.139065, 0.0, -0.059065]            # m, the centre of pixel (row 0, column 0)
        row_direction: [0.0, 0.0, 1.0]                 # unit, along increasing row index
        column_direction: [1.0, 0.0, 0.0]              # unit, along increasing column index
        pixel_spacing: [2.19e-3, 2.19e-3]              # m, [row, column]
        thickness: 5.0e-3                              # m
    image_topic: mri/image                             # input sensor_msgs/Image 32FC1, frame_id = slice, stamp = acquisition
    currents_topic: coil_currents                      # input sensor_msgs/JointState: the delivered currents, A
    field_topic: magnetic_field                        # input sensor_msgs/MagneticField, T
    slice_plan_topic: mri/slice_plan                   # input std_msgs/String (latched): the scanner's slice plan, JSON
    measured_tip_topic: catheter/measured_tip          # output geometry_msgs/PoseStamped, stamped with the image time
    measured_path_topic: catheter/measured_path        # output nav_msgs/Path: the tracked centreline
    measured_tip_cov_topic: catheter/measured_tip_cov  # output geometry_msgs/PoseWithCovarianceStamped, m^2
    diagnostics_topic: diagnostics                     # output diagnostic_msgs/DiagnosticArray: features, residual, confidence
    qos_depth: 10                                      # keep-last depth of the inputs and the outputs
    warn_throttle_period: 1.0                          # s between two warnings of one kind
