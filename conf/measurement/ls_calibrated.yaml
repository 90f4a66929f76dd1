# @package _global_
# The fused filter's measurement (conf/model/ins_fused.yaml): calibrated LS (conf/model/ls_calibrated.yaml), eq. 44's
# beam scale and bias fitted on the training trajectories, its covariance from the fit's residual std.
model:
  name: ins-fused-ls-calibrated
  display: IMU-aided filter fusing calibrated LS
  estimator:
    measurement_window: 1    # calibrated LS reads the current epoch alone
  measurement:
    estimator:
      _target_: dvl_deeponet.models.least_squares.CalibratedLeastSquares
      beam_angle_deg: ${data.beam_angle_deg}
      azimuths_deg: ${data.azimuths_deg}
      sigma: ${data.noise.sigma}
