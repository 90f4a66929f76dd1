# Lightning Trainer (Table 2: 100 epochs). Everything runs on the CPU.
_target_: dvl_deeponet.training.console.trainer   # lightning.pytorch.Trainer, its progress bar one over epochs
max_epochs: 100
accelerator: cpu
devices: 1
deterministic: true
num_sanity_val_steps: 0
enable_model_summary: false
log_every_n_steps: 10
enable_progress_bar: null   # null: a (rich) bar over epochs only when the output is a terminal
plugins:   # every checkpoint written whole or not at all (a full disk never truncates last.ckpt)
  - _target_: dvl_deeponet.training.checkpoints.AtomicCheckpointIO
