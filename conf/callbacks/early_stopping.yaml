# The default callbacks and Lightning's early stopping on the validation VRMSE:
#   python -m dvl_deeponet.run callbacks=early_stopping [callbacks.early_stopping.patience=5]
# A departure from the paper's setup (100 epochs, Table 2): the report says so.
defaults:
  - default
  - _self_

early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/vrmse
  mode: min
  patience: 10
