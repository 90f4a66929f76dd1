# @package _global_
# Paper Table 8, three-fold cross-validation of the noise-resilient scenario (variant I) on S1, S2, S3.
# The Kalman filter (model=kf) is a row the paper does not have.
#   python -m dvl_deeponet.run -m experiment=cross_validation [seeds=5]
defaults:
  - override /variant: I

study: cross_validation
members: ${seeds}  # the seeds of a vectorizable estimator train as one model, in the job of seed 0 (train.seed_block)
hydra:
  sweeper:
    params:
      model: ls,kf,beamsnet_v1,deeponet
      split: S1,S2,S3
      seed: range(0,${seeds})
