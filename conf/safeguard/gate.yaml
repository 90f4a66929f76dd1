# @package model
# The filter gate (dvl_deeponet/models/safeguard.py) behind any learned estimator: its velocity where the beam-space
# Kalman filter's posterior finds it within k standard deviations, else moved onto that ellipsoid. After training,
# the filter's process noise and then k are chosen on the validation trajectories with the kept weights (k = .inf:
# the network alone, 0: the filter alone), so validation can also decide that the gate stays open.
#   python -m dvl_deeponet.run model=cnn_kf_aug safeguard=gate
safeguard:
  _target_: dvl_deeponet.models.safeguard.FilterGate
  k: null                    # null: chosen from `grid` on validation after training; the logged config holds it
  grid: [0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, .inf]
  filter:
    _target_: dvl_deeponet.models.kalman.KalmanFilter
    process_noise: 0.08      # replaced by the best of `grid` on validation
    sigma: ${data.noise.sigma}
    grid: [0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.2]
    beam_angle_deg: ${data.beam_angle_deg}
    azimuths_deg: ${data.azimuths_deg}
tags:
  safeguard: gate
