# @package _global_
# Paper Table 6, beam measurement recovery: IMU + partial beams (variant III) on split S1.
# LS is undefined at epochs with fewer than three beams, so it has no row here; the Kalman filter (not in
# the paper) serves any number of beams.
#   python -m dvl_deeponet.run -m experiment=beam_recovery [seeds=5]
defaults:
  - override /variant: III
  - override /split: S1

study: beam_recovery
members: ${seeds}  # the seeds of a vectorizable estimator train as one model, in the job of seed 0 (train.seed_block)
hydra:
  sweeper:
    params:
      model: elc,elc_last_velocity,kf,missbeamnet,deeponet
      seed: range(0,${seeds})
