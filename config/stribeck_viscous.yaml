# Stribeck + viscous friction with a constant normal load: F = beta1 sgn(v) + beta2 exp(-mu|v|)
# sgn(v) + beta3 v (static limit beta1 + beta2 = 1.2 N, falling to 0.5 N plus 0.4 N s/m), a mild
# sine load, tracking y = 0.5 sin(0.8 t). Exercises the full friction law, and is the scenario
# friction identification is checked on.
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
