# Paper, Fig. 3, in wall-clock time with the real-time setup measured in docs/benchmarks.md:
# the scenario of paper_fig3_full_state.yaml, sampled by the wall clock (timing_mode realtime),
# the plant's sampler under SCHED_FIFO 80 and polling for the last 0.5 ms before each sample
# time (wakeup_spin_s), the controller's executor under SCHED_FIFO 70. Needs root,
# CAP_SYS_NICE or an rtprio limit (ulimit -r) of 80; without it the plant and the controller
# do not start and say why. benchmarks/soak.py --scenario takes it for the 10-minute soak.
/**:
  ros__parameters:
    sample_period_s: 0.01
    duration_s: 60.0
    timing_mode: realtime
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
    realtime_priority: 80
    wakeup_spin_s: 0.0005
    initial_position_m: 0.0
    initial_velocity_m_s: 0.0
    external_force:
      sine_amplitude_n: 1.9
      sine_frequency_rad_s: 1.25
controller:
  ros__parameters:
    realtime_priority: 70
    law: force_balance
    variant: full_state
    balance: applied
    g1: 2.0
    g2: 1.0
reference:
  ros__parameters:
    shape: sine
    amplitude_m: 1.0
    frequency_rad_s: 1.0
