# The prototype of Liu et al. (IEEE TBME), Sections IV-A and V-B. SI units.
# Values the paper does not give are marked ASSUMPTION with the reasoning.
catheter:
  length: 0.158            # m, "158.00 mm long"
  outer_diameter: 3.18e-3  # m, silicone tube T2011
  inner_diameter: 1.98e-3  # m
  youngs_modulus: 10.15e6  # Pa, the paper's fitted value (maker's range 1-50 MPa)
  poisson_ratio: 0.47      # G = E / (2 (1 + nu)); J = 2 I for the tube
  density: 1120.0          # kg/m^3, measured
  # ASSUMPTION (retardation_time, s): the silicone's internal damping, read only by the dynamic
  # model: a Kelvin-Voigt solid, moments E I (kappa + tau d kappa/dt). Not measured on this tube;
  # silicone elastomers' loss tangent near 1 Hz is about 0.03-0.1, and tau = 0.05 / (2 pi 1.3 Hz)
  # gives 0.05 at the first bending mode (damping ratio + 0.025 there). Kelvin-Voigt's loss grows
  # with frequency (omega tau), faster than a rubber's: it overdamps the fast modes of short
  # segments (above about 50 Hz), which a 5 Hz scan never resolves. 0 = perfectly elastic.
  retardation_time: 6.0e-3
environment:
  fluid_density: 1000.0    # kg/m^3, the catheter hangs in water
  # Base frame: z along the clamped catheter, base to tip; the catheter hangs
  # from the clamp, so gravity points along +z. x points against the field.
  gravity: [0.0, 0.0, 9.81]
  # The fluid's dynamic parameters (read only by the dynamic model, magcath_ros/model/dynamics.py;
  # each optional, these are the defaults). Per unit length of tube, D the outer diameter:
  fluid_viscosity: 1.0e-3  # Pa s, water at 20 degC
  # ASSUMPTION (added_mass_coefficient): the potential-flow value of a circular cylinder moving
  # sideways, 1: the displaced water, rho pi D^2 / 4 per metre, moves with the tube.
  added_mass_coefficient: 1.0
  # ASSUMPTION (normal_drag_coefficient): Morison's quadratic drag -1/2 rho C_d D |v_n| v_n with
  # the steady cross-flow C_d of a cylinder, 1.2 (Re ~ 100-1e5); not measured on this catheter.
  normal_drag_coefficient: 1.2
  # ASSUMPTION (viscous_drag_coefficient): a linear drag -C_v mu v_n so that small motions decay:
  # 8 pi = 25.1, between Lamb's Stokes-flow drag of a cylinder at Re ~ 1 (4 pi / 1.5 = 8.4) and the
  # Stokes boundary layer of a cylinder oscillating at 1.3 Hz (about 40); half of it tangentially.
  viscous_drag_coefficient: 25.132741228718345
  # ASSUMPTION (tangential_drag_coefficient): skin drag -1/2 rho C_t pi D |v_t| v_t along the
  # tube, C_t = 0.01 (a turbulent flat plate's order); small, as the tube hardly moves along itself.
  tangential_drag_coefficient: 0.01
coil_sets:
  - name: proximal
    # ASSUMPTION: the text does not say where the proximal set sits. 0.100 m from
    # the clamp (58 mm proximal of the tip) leaves the 18.55 mm proximal set and the
    # 19.05 mm distal set about 20 mm apart.
    position: 0.100
    # The set is a winding 18.55 mm long (Section IV-A) ending at its position: its torque
    # and weight are spread along it (beyond the paper, which lumps them at a point; set
    # length to 0 for the paper's point set).
    length: 0.01855
    # ASSUMPTION: the copper and epoxy of the winding stiffen the tube there by a factor the
    # text does not measure; 1 = no stiffening. `magcath fit --fit sections` estimates it
    # from sessions (the synthetic sample sessions were made with 3).
    stiffness_factor: 1.0
    # ASSUMPTION: not measured in the text. 130 turns of 38 AWG copper (0.10 mm
    # bare, 8.1e-9 m^2) on a 4.45 mm former is 1.8 m of wire, 1.3e-4 kg; the two
    # 30-turn side coils and the epoxy bring the set to about 3e-4 kg.
    mass: 3.0e-4
    # Thermal budget (the supervisor, magcath_ros/control/thermal.py), per coil:
    # ASSUMPTION (resistance, ohm): not measured in the text. 38 AWG copper (8.1e-9 m^2,
    # 1.72e-8 ohm m at 20 degC) is 2.12 ohm/m; the axial coil's 130 turns of 4.45 mm are
    # 1.82 m (3.86 ohm); a side coil's 30 turns of the 4.45 x 8.9 mm ellipse (perimeter
    # 21.6 mm) are 0.648 m (1.38 ohm). The leads are left out.
    # thermal_resistance (K/W): 23, measured at zero flow for an MR steering microcoil
    # catheter (Settecase et al., Acad Radiol 2011; 7.9 K/W at 1 cm^3/s), the worst case.
    # ASSUMPTION (thermal_time_constant, s): the copper's heat capacity alone times the
    # thermal resistance: axial 1.3e-4 kg x 385 J/(kg K) x 23 K/W = 1.2 s, side
    # 4.7e-5 kg x 385 x 23 = 0.42 s; the tube, epoxy and blood only add capacity and
    # slow the heating, so these err on the safe side.
    coils:
      # Axial coil: 130 turns, area of a 4.45 mm diameter loop, pi/4 * 4.45e-3^2.
      - {name: proximal_axial, turns: 130, area: 1.555e-5, axis: [0.0, 0.0, 1.0], max_current: 0.2,
         resistance: 3.86, thermal_resistance: 23.0, thermal_time_constant: 1.2}
      # Side coils: the X-shaped pair is modelled, as in the paper's eq. (1), by
      # its two orthogonal net moments along the local x and y axes.
      # ASSUMPTION (area): a 4.45 mm circle cut by a plane tilted 30 deg from the
      # axis is an ellipse of axes 4.45 mm and 4.45 / sin(30 deg) = 8.9 mm:
      # pi/4 * 4.45e-3 * 8.9e-3 = 3.11e-5 m^2.
      - {name: proximal_side_x, turns: 30, area: 3.11e-5, axis: [1.0, 0.0, 0.0], max_current: 0.2,
         resistance: 1.38, thermal_resistance: 23.0, thermal_time_constant: 0.42}
      - {name: proximal_side_y, turns: 30, area: 3.11e-5, axis: [0.0, 1.0, 0.0], max_current: 0.2,
         resistance: 1.38, thermal_resistance: 23.0, thermal_time_constant: 0.42}
  - name: distal
    position: 0.158        # m, the distal set ends at the tip (frame N+1 of eq. (3)-(4) for a point set)
    length: 0.01905        # m, Section IV-A: its torque and weight are spread along the last 19.05 mm
    stiffness_factor: 1.0  # ASSUMPTION as for the proximal set
    mass: 3.0e-4           # kg, ASSUMPTION as for the proximal set
    # resistance, thermal_resistance, thermal_time_constant: as for the proximal set (see there)
    coils:
      - {name: distal_axial, turns: 130, area: 1.555e-5, axis: [0.0, 0.0, 1.0], max_current: 0.2,
         resistance: 3.86, thermal_resistance: 23.0, thermal_time_constant: 1.2}
      - {name: distal_side_x, turns: 30, area: 3.11e-5, axis: [1.0, 0.0, 0.0], max_current: 0.2,
         resistance: 1.38, thermal_resistance: 23.0, thermal_time_constant: 0.42}
      - {name: distal_side_y, turns: 30, area: 3.11e-5, axis: [0.0, 1.0, 0.0], max_current: 0.2,
         resistance: 1.38, thermal_resistance: 23.0, thermal_time_constant: 0.42}
external_loads:
  tip_force: [0.0, 0.0, 0.0]   # N, the paper's virtual rest-shape force (0: straight rest shape)
  tip_moment: [0.0, 0.0, 0.0]  # N m
