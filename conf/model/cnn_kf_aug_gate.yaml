# @package _global_
# Vanilla-CNN on the Kalman filter with fresh noise (conf/model/cnn_kf_aug.yaml) behind the filter's gate
# (conf/safeguard/gate.yaml): the same as `model=cnn_kf_aug safeguard=gate`, as one model a sweep can list.
defaults:
  - cnn_kf_aug
  - /safeguard/gate
  - _self_

model:
  name: cnn-kf-aug-gate
  display: Vanilla-CNN on KF (residual), fresh noise, behind the KF gate
  order: {paper: 8, beyond: 9}
