note: 'SYNTHETIC session written by bags/make_image_session.py: the simulated scanner''s
  images of msg_config/prototype_as_built.yaml at N = 100'
catheter_file: msg_config/prototype_as_built.yaml
youngs_modulus: 12180000.0
tip_force:
- 0.0003
- 0.0
- 0.0
field:
- -3.0
- 0.0
- 0.0
slices:
- frame_id: coronal
  origin:
  - -0.139065
  - 0.0
  - -0.05906499999999999
  row_direction:
  - 0.0
  - 0.0
  - 1.0
  column_direction:
  - 1.0
  - 0.0
  - 0.0
  pixel_spacing:
  - 0.00219
  - 0.00219
  thickness: 0.005
image_shape:
- 128
- 128
echo_time: 0.005
snr: 20.0
seed: 20260620
steps:
- currents_mA: {}
  true_tip_m:
  - 0.004377741
  - 0.0
  - 0.157926969
- currents_mA:
    proximal_axial: 50.0
  true_tip_m:
  - -0.028920934
  - 0.0
  - 0.154647684
- currents_mA:
    proximal_axial: 100.0
  true_tip_m:
  - -0.054788524
  - 0.0
  - 0.145536866
- currents_mA:
    proximal_axial: 150.0
  true_tip_m:
  - -0.072193176
  - 0.0
  - 0.135395586
- currents_mA:
    proximal_axial: 200.0
  true_tip_m:
  - -0.083666098
  - 0.0
  - 0.126371019
- currents_mA:
    proximal_axial: 200.0
    distal_axial: 50.0
  true_tip_m:
  - -0.093069151
  - 0.0
  - 0.11585177
- currents_mA:
    proximal_axial: 200.0
    distal_axial: 100.0
  true_tip_m:
  - -0.09754107
  - 0.0
  - 0.109468752
- currents_mA:
    proximal_axial: 200.0
    distal_axial: 150.0
  true_tip_m:
  - -0.100024257
  - 0.0
  - 0.105346886
- currents_mA:
    proximal_axial: 200.0
    distal_axial: 200.0
  true_tip_m:
  - -0.101574612
  - 0.0
  - 0.102494618
- currents_mA:
    distal_axial: 200.0
  true_tip_m:
  - -0.072548625
  - 0.0
  - 0.130047015
