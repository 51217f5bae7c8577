note: SYNTHETIC sessions written by bags/make_sessions.py; the truth model is bench/reference/kirchhoff.py
youngs_modulus: 10150000.0
section_lengths:
  proximal: 0.01855
  distal: 0.01905
section_stiffness_factor: 3.0
field:
- -3.0
- 0.0
- 0.0
pixel: 0.00219
noise_per_axis: 0.0014136389213657073
picks: 19
seed: 20160614
cases:
  case_1a:
    rest_curvature:
    - 0.0
    - 0.6
    - 0.0
    steps_mA:
    - {}
    - proximal_axial: 50.0
    - proximal_axial: 100.0
    - proximal_axial: 150.0
    - proximal_axial: 200.0
    - proximal_axial: 200.0
      distal_axial: 50.0
    - proximal_axial: 200.0
      distal_axial: 100.0
    - proximal_axial: 200.0
      distal_axial: 150.0
    - proximal_axial: 200.0
      distal_axial: 200.0
  case_1b:
    rest_curvature:
    - 0.0
    - -0.4
    - 0.0
    steps_mA:
    - {}
    - proximal_axial: -50.0
    - proximal_axial: -100.0
    - proximal_axial: -150.0
    - proximal_axial: -200.0
    - proximal_axial: -200.0
      distal_axial: 50.0
    - proximal_axial: -200.0
      distal_axial: 100.0
    - proximal_axial: -200.0
      distal_axial: 150.0
    - proximal_axial: -200.0
      distal_axial: 200.0
  case_1c:
    rest_curvature:
    - 0.0
    - 0.8
    - 0.0
    steps_mA:
    - {}
    - proximal_axial: 50.0
    - proximal_axial: 100.0
    - proximal_axial: 150.0
    - proximal_axial: 200.0
    - proximal_axial: 200.0
      distal_axial: -50.0
    - proximal_axial: 200.0
      distal_axial: -100.0
    - proximal_axial: 200.0
      distal_axial: -150.0
    - proximal_axial: 200.0
      distal_axial: -200.0
  case_1d:
    rest_curvature:
    - 0.0
    - -0.7
    - 0.0
    steps_mA:
    - {}
    - proximal_axial: -50.0
    - proximal_axial: -100.0
    - proximal_axial: -150.0
    - proximal_axial: -200.0
    - proximal_axial: -200.0
      distal_axial: -50.0
    - proximal_axial: -200.0
      distal_axial: -100.0
    - proximal_axial: -200.0
      distal_axial: -150.0
    - proximal_axial: -200.0
      distal_axial: -200.0
  case_2a:
    rest_curvature:
    - 0.0
    - 0.5
    - 0.0
    steps_mA:
    - {}
    - distal_axial: 100.0
    - distal_axial: 200.0
    - distal_axial: 200.0
      distal_side_x: 50.0
    - distal_axial: 200.0
      distal_side_x: 100.0
    - distal_axial: 200.0
      distal_side_x: 150.0
    - distal_axial: 200.0
      distal_side_x: 200.0
  case_2b:
    rest_curvature:
    - 0.0
    - -0.3
    - 0.0
    steps_mA:
    - {}
    - distal_axial: 100.0
    - distal_axial: 200.0
    - distal_axial: 200.0
      distal_side_x: -50.0
    - distal_axial: 200.0
      distal_side_x: -100.0
    - distal_axial: 200.0
      distal_side_x: -150.0
    - distal_axial: 200.0
      distal_side_x: -200.0
