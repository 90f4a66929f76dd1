# @package _global_
# Paper Table 6, beam measurement recovery: IMU + partial beams (variant III) on split S1.
# LS is undefined at epochs with fewer than three beams, so it has no row here; the Kalman filter (not in
# the paper) serves any number of beams.
#   python -m dvl_deeponet.run -m experiment=beam_recovery [seeds=5]
defaults:
  - override /variant: III
  - override /split: S1

study: beam_recovery
members: ${seeds}  # a job trains a block of seeds: as one model where the estimator allows it (members.py)
hydra:
  sweeper:
    params:
      model: elc,elc_last_velocity,kf,missbeamnet,deeponet
      seed: range(0,${seeds},${members})  # one job per block of `members` seeds (train.seed_block)
