# Classical least squares on the current four beams (eq. 4): model-based, no training.
name: ls
display: Classical LS
order: {paper: 0, beyond: 0}
estimator:
  _target_: dvl_deeponet.models.least_squares.LeastSquares
  beam_angle_deg: ${data.beam_angle_deg}
  azimuths_deg: ${data.azimuths_deg}
  sigma: ${data.noise.sigma}   # the beams' noise std of the analytic covariance sigma^2 (H^T M H)^-1
