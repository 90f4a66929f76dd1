# The callbacks of every training run, built in this order (dvl_deeponet.training.build.build_callbacks).
# Add more from the command line, e.g. `callbacks=early_stopping` (these three and early stopping).
best:   # the checkpoint a run keeps and tests: its lowest validation VRMSE (selection on validation only)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  monitor: val/vrmse
  mode: min
  save_top_k: 1
  filename: best-{epoch}
  dirpath: null   # null: the run's checkpoints folder (build.checkpoint_dir)
# last.ckpt of every epoch, to resume from: since Lightning 2.6 `save_last=True` beside a monitor writes it
# only in epochs that improve the monitored score. After `best`, so that it holds the best so far.
last:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  filename: last
  dirpath: null   # null: the run's checkpoints folder (build.checkpoint_dir)
seed_each_epoch:   # dropout of a resumed epoch draws what it drew uninterrupted
  _target_: dvl_deeponet.training.callbacks.SeedEachEpoch
  seed: ${seed}
