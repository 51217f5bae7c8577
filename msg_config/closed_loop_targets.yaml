# Targets for `magcath targets msg_config/closed_loop_targets.yaml` and `magcath demo --closed-loop`.
# Positions in m in the base frame (the clamp: z along the unloaded catheter), dwell in s.
# Each lies in the as-built catheter's workspace (msg_config/prototype_as_built.yaml): in
# `magcath demo --closed-loop` the closed loop ends 0.2-0.5 mm from each, while the nominal
# model's currents for them (open loop) miss by 5.0, 1.1 and 3.3 mm.
frame: catheter_base
targets:
  - {position: [-0.0594, -0.0015, 0.1415], dwell: 3.0}
  - {position: [0.0634, 0.0031, 0.1395], dwell: 3.0}
  - {position: [-0.0313, 0.0, 0.1537], dwell: 3.0}
