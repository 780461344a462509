# Stribeck + viscous friction on a constant load, as config/stribeck_viscous.yaml: static limit
# 1.2 N falling to 0.5 N plus 0.4 N s/m, m = 2, alpha = 0.5, a mild sine load, y = 0.5 sin(0.8 t).
/**:
  ros__parameters:
    sample_period_s: 0.01
    duration_s: 60.0
    mass_kg: 2.0
    alpha_n_per_m: 0.5
    friction:
      beta1_n: 0.5
      beta2_n: 0.7
      mu_s_per_m: 3.0
      beta3_n_s_per_m: 0.4
    normal_load:
      shape: constant
      value: 1.0
    measure_velocity: true
plant:
  ros__parameters:
    external_force:
      sine_amplitude_n: 0.3
      sine_frequency_rad_s: 0.5
controller:
  ros__parameters:
    law: force_balance
    variant: full_state
    g1: 2.0
    g2: 1.0
reference:
  ros__parameters:
    shape: sine
    amplitude_m: 0.5
    frequency_rad_s: 0.8
