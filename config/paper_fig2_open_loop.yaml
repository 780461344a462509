# Paper, Fig. 2: the uncontrolled oscillator (tau2 = 0). m = 1, alpha = 1, Coulomb friction
# beta1 = 1 on the position-dependent normal load phi = 1 + 1.5 x (eq. 4, no contact for
# x <= -2/3), forced by tau1 = 1.9 sin(1.25 t), starting at rest at x = 0. Its phase portrait
# shows the sticking set and the sliding band; 1500 s as in the paper.
/**:
  ros__parameters:
    duration_s: 1500.0
    sample_period_s: 0.01
    mass_kg: 1.0
    alpha_n_per_m: 1.0
    friction:
      beta1_n: 1.0
      beta2_n: 0.0
      beta3_n_s_per_m: 0.0
    normal_load:
      shape: linear
      k_per_m: 1.5
    measure_velocity: true
plant:
  ros__parameters:
    initial_position_m: 0.0
    initial_velocity_m_s: 0.0
    external_force:
      sine_amplitude_n: 1.9
      sine_frequency_rad_s: 1.25
controller:
  ros__parameters:
    law: none
reference:
  ros__parameters:
    shape: constant
    offset_m: 0.0
