# Parameters of the scanner simulator (magcath scanner-sim --ros-args --params-file msg_config/scanner_sim.yaml).
# These are the defaults the node declares; every parameter is read-only (restart to change it).
catheter_scanner_sim:
  ros__parameters:
    catheter_file: ""                             # the simulated catheter; "" = the installed msg_config/prototype_as_built.yaml
    segments: 100                                 # N of the simulated catheter (fine: it stands in for the real one)
    scheme: midpoint                              # midpoint (second order) or paper
    rtol: 1.0e-10                                 # solver residual tolerance, relative to the largest moment
    max_iterations: 200                           # Newton iterations per solve
    base_frame: catheter_base                     # frame of the clamp: every output uses it
    field: [-3.0, 0.0, 0.0]                       # T, the scanner's field in the base frame
    frame_rate: 5.0                               # Hz, tracking images per second
    latency_frames: 1                             # frame periods from an image to its tracked tip
    tracking_noise: 5.0e-4                        # m, standard deviation of the tracked tip, per axis
    current_time_constant: 0.02                   # s, the amplifiers' first-order lag
    seed: 0                                       # seed of the tracking noise (the same run repeats exactly)
    dynamics: true                                # the catheter moves in water between images (false: quasi-static)
    dynamics_step: 0.01                           # s, the dynamics' integration step
    acquisition_time: 0.0                         # s, the window an image averages the moving shape over (0: an instant)
    true_tip_rate: 50.0                           # Hz, true tip samples while dynamics is on
    publish_measured_path: true                   # pick the centreline on each image (as the sample sessions)
    path_points: 19                               # points picked per image, clamp to tip
    path_pixel: 2.19e-3                           # m, the image's in-plane pixel
    command_topic: coil_currents_cmd              # input sensor_msgs/JointState, effort = A
    currents_topic: coil_currents                 # output sensor_msgs/JointState: the delivered currents
    field_topic: magnetic_field                   # output sensor_msgs/MagneticField, T
    measured_tip_topic: catheter/measured_tip     # output geometry_msgs/PoseStamped, stamped with the image time
    measured_path_topic: catheter/measured_path   # output nav_msgs/Path: the picked centreline
    true_tip_topic: catheter/true_tip             # output geometry_msgs/PoseStamped: the noise-free tip ("" = off)
    markers_topic: catheter/measured_markers      # output visualization_msgs/MarkerArray: measured tip and path (while subscribed)
    currents_period: 0.02                         # s between two coil_currents while the currents change
    field_period: 0.5                             # s between two magnetic_field (and coil_currents) messages
    qos_depth: 10                                 # keep-last depth of the input and the outputs
    warn_throttle_period: 1.0                     # s between two warnings of one kind
    images: false                                 # true: one MR image per planned slice of each frame on mri/image (the tracker node finds the tip)
    slices:                                       # the slice plan (SI, base frame; docs/imaging.md); a list of mappings
      - frame_id: coronal                         # the paper's slice: x-z through the clamp, centred on the reach
        origin: [-0.139065, 0.0, -0.059065]     # m, the centre of pixel (row 0, column 0)
        row_direction: [0.0, 0.0, 1.0]            # unit, along increasing row index (down the catheter)
        column_direction: [1.0, 0.0, 0.0]         # unit, along increasing column index
        pixel_spacing: [2.19e-3, 2.19e-3]         # m, [row, column]: the paper's 2.19 mm
        thickness: 5.0e-3                         # m (ASSUMPTION: the paper does not give it)
    image_shape: [128, 128]                       # rows, columns of each image (ASSUMPTION)
    echo_time: 5.0e-3                             # s, the gradient echo's TE (ASSUMPTION)
    snr: 20.0                                     # water signal / noise sigma (ASSUMPTION)
    ideal_tracking_with_images: false             # with images, still publish the ideal measured_tip and measured_path
    image_topic: mri/image                        # output sensor_msgs/Image 32FC1, frame_id = slice, stamp = image time
    slice_plan_topic: mri/slice_plan              # output std_msgs/String (latched): the slice plan as JSON
    slice_plan_request_topic: mri/slice_plan_request  # input std_msgs/String: a new plan (JSON) for the next images
