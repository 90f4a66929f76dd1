# @package _global_
# DVL-DeepONet in residual form: v_hat = v_KF + DeepONet(B_k, tau_k). The Kalman filter (conf/model/kf.yaml)
# runs over the same window; its process noise is tuned on the validation trajectories before training.
defaults:
  - deeponet@model
  - physics/kf
  - _self_

data:
  window: 10
model:
  name: deeponet-kf
  display: DeepONet on KF (residual)
  order: {paper: 8, beyond: 6}
