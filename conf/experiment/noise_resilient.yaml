# @package _global_
# Paper Table 4, noise-resilient estimation: IMU + noisy DVL (variant I) on split S1.
# The Kalman filter (model=kf) is a row the paper does not have.
#   python -m dvl_deeponet.run -m experiment=noise_resilient [seeds=5]
defaults:
  - override /variant: I
  - override /split: S1

study: noise_resilient
members: ${seeds}  # the seeds of a vectorizable estimator train as one model, in the job of seed 0 (train.seed_block)
hydra:
  sweeper:
    params:
      model: ls,kf,cnn,beamsnet_v1,deeponet
      seed: range(0,${seeds})
