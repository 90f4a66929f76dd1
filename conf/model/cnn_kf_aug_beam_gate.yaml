# @package _global_
# Vanilla-CNN on the Kalman filter with fresh noise (conf/model/cnn_kf_aug.yaml) behind the beam gate
# (conf/safeguard/beam_gate.yaml): the same as `model=cnn_kf_aug safeguard=beam_gate`, as one model a sweep can list.
defaults:
  - cnn_kf_aug
  - /safeguard/beam_gate
  - _self_

model:
  name: cnn-kf-aug-beam-gate
  display: Vanilla-CNN on KF (residual), fresh noise, behind the beam gate
  order: {paper: 8, beyond: 10}
