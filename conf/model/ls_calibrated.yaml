# Least squares on beams with the scale factor and bias of eq. 44 fitted per beam on the training trajectories:
# model-based, no training; the drift floor of an estimator without memory.
name: ls-calibrated
display: Calibrated LS
order: {paper: 0.5, beyond: 0.5}
estimator:
  _target_: dvl_deeponet.models.least_squares.CalibratedLeastSquares
  beam_angle_deg: ${data.beam_angle_deg}
  azimuths_deg: ${data.azimuths_deg}
  sigma: ${data.noise.sigma}   # the beams' noise std of the analytic covariance sigma^2 (H^T M H)^-1
