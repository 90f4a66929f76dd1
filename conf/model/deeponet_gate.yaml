# @package _global_
# The paper's DeepONet (conf/model/deeponet.yaml) behind the Kalman filter's gate (conf/safeguard/gate.yaml), k chosen
# on validation after training: the same as `model=deeponet safeguard=gate`, as one model a sweep can list.
defaults:
  - deeponet@model
  - /safeguard/gate
  - _self_

model:
  name: deeponet-gate
  display: DVL-DeepONet behind the KF gate
  order: {paper: 8, beyond: 3}
