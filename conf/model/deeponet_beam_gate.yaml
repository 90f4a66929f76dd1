# @package _global_
# The paper's DeepONet (conf/model/deeponet.yaml) behind the beam gate (conf/safeguard/beam_gate.yaml), k chosen on
# validation after training: the same as `model=deeponet safeguard=beam_gate`, as one model a sweep can list.
defaults:
  - deeponet@model
  - /safeguard/beam_gate
  - _self_

model:
  name: deeponet-beam-gate
  display: DVL-DeepONet behind the beam gate
  order: {paper: 8, beyond: 4}
