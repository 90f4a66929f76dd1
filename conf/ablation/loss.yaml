# @package _global_
# Eq. 34 in m/s (this project's) instead of the MSE of the standardized velocity + 0.1 beam MSE.
model:
  estimator:
    normalized_target: false
  tags: {ablation: loss}
