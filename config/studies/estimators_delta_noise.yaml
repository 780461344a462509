# Which estimator, at which sample period, for a stage whose only sensor is a 1 um encoder with
# position noise? RMS tracking error and the total variation of the force command (actuator
# wear, excited resonances) of every estimator and the sampled ideal control, over Delta x
# encoder noise: the paper's Fig. 3 plant and reference (position only), two noise seeds each.
name: estimators_delta_noise
scenario: ../paper_fig3_position_only.yaml
window_start_s: 10.0
set:
  shared.duration_s: 30.0
  plant.encoder.counts_per_m: 1.0e+6
  # model_residual with the true friction law as its model (a perfect identification)
  controller.model.beta1_n: 1.0
  controller.model.load_k_per_m: 1.5
  # reversal and rest guards above the velocity noise of the noisiest cell
  controller.predictive.guard_speed_m_s: 0.02
  controller.model.rest_speed_m_s: 0.02
axes:
  - name: estimator
    cases:
      force_balance: {controller.estimator: force_balance}
      eso: {controller.estimator: eso}
      dob: {controller.estimator: dob}
      predictive: {controller.estimator: predictive}
      model_residual: {controller.estimator: model_residual}
      ideal: {controller.law: ideal}
  - parameter: shared.sample_period_s
    values: [0.0025, 0.005, 0.01, 0.02]
  - parameter: plant.encoder.position_noise_m
    values: [0.0, 1.0e-6, 3.0e-6, 1.0e-5]
seeds:
  replicates: 2
  parameters: [plant.encoder.seed]
metrics: [rms_tracking_error_m, max_tracking_error_m, control_total_variation_n,
          rms_control_force_n, stuck_fraction, wall_time_s]
summary:
  metric: rms_tracking_error_m
  by: estimator
  goal: min
figures:
  - name: estimators_delta_noise
    metrics: [rms_tracking_error_m, control_total_variation_n]
    x: shared.sample_period_s
    y: plant.encoder.position_noise_m
    panels: estimator
    log: true
