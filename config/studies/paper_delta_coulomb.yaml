# How fast must the paper's controller sample, for how much Coulomb friction, when its only
# position sensor is a noisy 1 um encoder, and what does a velocity sensor buy? RMS tracking
# error and the force command's total variation of the force-balance estimator (eq. 10), both
# variants, over Delta x beta1: the paper's Fig. 3 plant and reference, four noise seeds each.
# Runs on the compiled engine: 240 points of 60 s, up to 120 000 samples a point.
name: paper_delta_coulomb
scenario: ../paper_fig3_full_state.yaml
engine: compiled
window_start_s: 20.0
set:
  plant.encoder.counts_per_m: 1.0e+6
  plant.encoder.position_noise_m: 1.0e-6
  plant.encoder.velocity_noise_m_s: 1.0e-3
axes:
  - name: variant
    cases:
      full_state: {controller.variant: full_state}
      position_only: {controller.variant: position_only}
  - parameter: shared.sample_period_s
    values: [0.0005, 0.001, 0.002, 0.005, 0.01, 0.02]
  - parameter: shared.friction.beta1_n
    values: [0.25, 0.5, 1.0, 2.0, 4.0]
seeds:
  replicates: 4
  parameters: [plant.encoder.seed]
metrics: [rms_tracking_error_m, max_tracking_error_m, control_total_variation_n,
          rms_estimation_error_n, stuck_fraction, wall_time_s]
summary:
  metric: rms_tracking_error_m
  by: variant
  goal: min
figures:
  - name: paper_delta_coulomb
    metrics: [rms_tracking_error_m, control_total_variation_n]
    x: shared.sample_period_s
    y: shared.friction.beta1_n
    panels: variant
    log: true
