# @package _global_
# III: one branch for every missing-beam pattern (the training corruption stays).
model:
  estimator:
    pattern_branches: false
  tags: {ablation: branches}
