# @package model
# The filter gate (dvl_deeponet/models/safeguard.py) behind any learned estimator: its velocity where the beam-space
# Kalman filter's posterior finds it within k standard deviations, else moved onto that ellipsoid. After training,
# the filter's process noise and then k are chosen on the validation trajectories with the kept weights (k = .inf:
# the network alone, 0: the filter alone), so validation can also decide that the gate stays open.
#   python -m dvl_deeponet.run model=cnn_kf_aug safeguard=gate
safeguard:
  _target_: dvl_deeponet.models.safeguard.FilterGate
  reference: filter          # the windowed Kalman filter; beams: the current epoch alone (conf/safeguard/beam_gate.yaml)
  k: null                    # null: chosen from `grid` on validation after training; the checkpoint holds it
  grid: [0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, .inf]
  # The input guard: the filter alone on epochs whose IMU input is farther (Mahalanobis) from the training inputs
  # than the quantile q of the training epochs' own distances; q chosen with k on validation (null: no guard, which
  # a tie picks). Mean, precision and threshold are fitted on the training trajectories (kept in the checkpoint).
  guard_quantile: null
  guard_grid: [null, 1.0, 0.999, 0.99, 0.95]
  guard_mean: null
  guard_precision: null
  guard_threshold: null
  filter:
    _target_: dvl_deeponet.models.kalman.KalmanFilter
    process_noise: 0.08      # the best of `grid` on validation replaces it (in the checkpoint)
    sigma: ${data.noise.sigma}
    grid: [0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.2]
    beam_angle_deg: ${data.beam_angle_deg}
    azimuths_deg: ${data.azimuths_deg}
tags:
  safeguard: gate
