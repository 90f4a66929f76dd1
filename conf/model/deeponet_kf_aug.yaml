# @package _global_
# DeepONet on the Kalman filter (conf/model/deeponet_kf.yaml) trained on fresh beam noise every epoch: the
# network cannot fit one noise draw of the training trajectories. Validation and test inputs are unchanged.
defaults:
  - deeponet_kf
  - _self_

data:
  noise:
    resample_train: true
model:
  name: deeponet-kf-aug
  display: DeepONet on KF (residual), fresh noise
  order: {paper: 8, beyond: 7}
