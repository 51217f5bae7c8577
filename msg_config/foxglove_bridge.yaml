# Parameters of the Foxglove bridge (magcath foxglove --ros-args --params-file msg_config/foxglove_bridge.yaml).
# These are the defaults the node declares; every parameter is read-only (restart to change it).
# View only: the server advertises no client publishing, services or parameters.
magcath_foxglove:
  ros__parameters:
    host: 127.0.0.1                               # address of the WebSocket server (0.0.0.0: every interface)
    port: 8765                                    # Foxglove's usual port; ws://HOST:PORT in Foxglove's "Open connection"
    topics: [""]                                  # topics to stream; [""]: the package's (the recorder's, mri/image, mri/slice_plan)
    discovery_period: 0.25                        # s between polls of the ROS graph for wanted topics
    queue_depth: 10                               # keep-last depth of each subscription
