# Parameters of the OpenIGTLink bridge (magcath igtl --ros-args --params-file msg_config/igtl_bridge.yaml).
# These are the defaults the node declares; every parameter is read-only (restart to change it).
# It takes targets and images only: coil currents are never accepted over OpenIGTLink.
catheter_igtl:
  ros__parameters:
    mode: server                                  # server (Slicer's OpenIGTLinkIF connects as a client) or client
    host: 127.0.0.1                               # server: the address to listen on (0.0.0.0: every interface); client: Slicer's
    port: 18944                                   # OpenIGTLink's port
    # T_ras_base, row by row: p_RAS[mm] = R p_base[mm] + t[mm], rigid. The base frame is the
    # clamp's (msg_config/prototype.yaml): z along the clamped catheter from base to tip, gravity
    # along +z (the catheter hangs from the clamp), x against the scanner's field. Identity: the
    # clamp at the RAS origin, base x = R, y = A, z = S. docs/bridges.md: registering the clamp.
    registration: [1.0, 0.0, 0.0, 0.0,
                   0.0, 1.0, 0.0, 0.0,
                   0.0, 0.0, 1.0, 0.0,
                   0.0, 0.0, 0.0, 1.0]
    base_frame: catheter_base                     # frame of the clamp: targets are published in it
    target_device: Target                         # TRANSFORM or POINT (one point) taken as the tip target
    image_device: MRImage                         # IMAGE (one scalar slice) taken as the MR image
    image_frame_id: igtl_image                    # frame_id of mri/image and of its slice in mri/slice_plan
    status_sources: [catheter_inverse, catheter_feedback]  # diagnostics sent as STRING CatheterStatus
    tip_topic: catheter/tip                       # input: TRANSFORM CatheterTip
    path_topic: catheter/path                     # input: POLYDATA Catheter
    measured_tip_topic: catheter/measured_tip     # input: TRANSFORM CatheterTipMeasured
    measured_path_topic: catheter/measured_path   # input: POLYDATA CatheterMeasured
    diagnostics_topic: diagnostics                # input: STRING CatheterStatus
    target_topic: catheter/target_tip             # output geometry_msgs/PoseStamped (m, base frame)
    image_topic: mri/image                        # output sensor_msgs/Image 32FC1
    slice_plan_topic: mri/slice_plan              # output std_msgs/String, JSON {"slices": [...]}, latched
    reconnect_period: 1.0                         # s between two connection attempts (client mode)
    qos_depth: 10                                 # keep-last depth of the inputs and outputs
    warn_throttle_period: 1.0                     # s between two warnings of one kind
