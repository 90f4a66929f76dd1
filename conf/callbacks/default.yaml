# The callbacks of every training run, built in this order (dvl_deeponet.training.build.build_callbacks).
# Add more from the command line, e.g. `callbacks=early_stopping` (these three and early stopping).
best:   # the checkpoint a run keeps and tests: its lowest validation VRMSE (selection on validation only)
  _target_: dvl_deeponet.training.checkpoints.BestCheckpoint   # kept in memory, written once at the end or on a stop
  monitor: val/vrmse
  mode: min
  filename: best-{epoch}
  dirpath: null   # null: the run's checkpoints folder (build.checkpoint_dir)
# last.ckpt, the last whole epoch to resume from: written every every_n_epochs epochs, at the end of the training and
# on a stop signal (SIGTERM, SIGINT); a SIGKILL loses at most every_n_epochs epochs. After `best`, so that it holds the
# best so far (its score, epoch and weights: a resumed run keeps what the uninterrupted one keeps).
last:
  _target_: dvl_deeponet.training.checkpoints.LastCheckpoint
  filename: last
  every_n_epochs: 10   # 1: every epoch (~5 ms a write)
  dirpath: null   # null: the run's checkpoints folder (build.checkpoint_dir)
seed_each_epoch:   # dropout of a resumed epoch draws what it drew uninterrupted
  _target_: dvl_deeponet.training.callbacks.SeedEachEpoch
  seed: ${seed}
