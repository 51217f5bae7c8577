# Targets for `magcath targets msg_config/closed_loop_targets.yaml` and `magcath demo --closed-loop`.
# Positions in m in the base frame (the clamp: z along the unloaded catheter), dwell in s.
# Each lies in the as-built catheter's workspace (msg_config/prototype_as_built.yaml), where
# the nominal model's currents (open loop) miss it by millimetres; a dwell of 3 s is the
# 15 frames at 5 Hz in which issue 19 asks the loop to settle a swinging catheter. What the
# demo's loop does with them, it prints (docs/closed_loop.md).
frame: catheter_base
targets:
  - {position: [-0.0594, -0.0015, 0.1415], dwell: 3.0}
  - {position: [0.0634, 0.0031, 0.1395], dwell: 3.0}
  - {position: [-0.0313, 0.0, 0.1537], dwell: 3.0}
