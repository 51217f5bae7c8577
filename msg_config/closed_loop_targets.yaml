# Targets for `magcath targets msg_config/closed_loop_targets.yaml` and `magcath demo --closed-loop`.
# Positions in m in the base frame (the clamp: z along the unloaded catheter), dwell in s.
# Each lies in the as-built catheter's workspace (msg_config/prototype_as_built.yaml), where
# the nominal model's currents (open loop) miss it by millimetres. A dwell of 6 s is the
# 30 frames at 5 Hz of bench/closed_loop.py's dynamic sweep: the demo says whether the loop
# ended each dwell within 1 mm (its exit status), and how long the swinging catheter took to
# stay within 1 mm against the 3 s that issue 19 asks for (docs/closed_loop.md).
frame: catheter_base
targets:
  - {position: [-0.0594, -0.0015, 0.1415], dwell: 6.0}
  - {position: [0.0634, 0.0031, 0.1395], dwell: 6.0}
  - {position: [-0.0313, 0.0, 0.1537], dwell: 6.0}
