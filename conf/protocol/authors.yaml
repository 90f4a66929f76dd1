# @package _global_
# The protocol of the authors' released notebooks (ansfl/DVL-DeepONet) wherever it differs from this project's
# (docs/design.md, "Two protocols"): their network, III's eleven branches and training corruption, a trunk on one
# global clock, the standardized-target loss, AdamW with weight decay 1e-5, ReduceLROnPlateau and early stopping on
# the validation loss, gradient clipping, the best validation loss kept, no outages in validation or test (III).
# Data loading, the eq. 44 noise and the scored epochs stay this project's.
#   python -m dvl_deeponet.run protocol=authors variant=III
defaults:
  - override /model: deeponet_authors
  - override /callbacks: authors

protocol: authors
data:
  clock: global              # the trunk reads the time on one clock through trajectories 1..13
  imu_interval: authors      # u_k over [t_{k-1}, t_k)
  outage:
    subsets: []              # III: no outages in any data; the model drops beams in training (model.corruption)
module:
  gradient_clip_norm: 5.0
  lr_scheduler:
    _target_: torch.optim.lr_scheduler.ReduceLROnPlateau
    _partial_: true
    mode: min
    patience: 10
    factor: 0.5
trainer:
  max_epochs: ${model.networks.${variant.name}.max_epochs}
