# protocol=authors: the best validation loss kept, and early stopping on it (the released notebooks).
defaults:
  - default
  - _self_

best:
  monitor: val/loss
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/loss
  mode: min
  patience: 20
  min_delta: 1.0e-6
