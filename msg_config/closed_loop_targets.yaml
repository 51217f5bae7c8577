# Targets for `magcath targets msg_config/closed_loop_targets.yaml` and `magcath demo --closed-loop`.
# Positions in m in the base frame (the clamp: z along the unloaded catheter), dwell in s.
# Each is a tip the as-built catheter (msg_config/prototype_as_built.yaml) reaches; the nominal
# model's currents for it miss by 4.4, 1.3 and 4.3 mm (open loop).
frame: catheter_base
targets:
  - {position: [-0.0594, -0.0015, 0.1415], dwell: 3.0}
  - {position: [0.0634, 0.0031, 0.1395], dwell: 3.0}
  - {position: [-0.0313, 0.0, 0.1537], dwell: 3.0}
