# @package model
# The filter gate (conf/safeguard/gate.yaml) against the current epoch's beams alone instead of the windowed Kalman
# filter: innovation gating, v_hat kept within k sigma of LS, P = sigma^2 (H^T M H)^-1 where the beams observe v.
# Without memory it cannot lag behind a manoeuvre (a random-walk filter's posterior can, and is then overconfident).
#   python -m dvl_deeponet.run model=cnn_kf_aug safeguard=beam_gate
defaults:
  - gate
  - _self_

safeguard:
  reference: beams
tags:
  safeguard: beam-gate
