# @package _global_
# Optuna (TPE) search of DVL-DeepONet-I's hyper-parameters on split S1, minimizing the validation VRMSE of
# each trial's kept checkpoint (val/vrmse_best: the test trajectories are never scored for the choice).
#   python -m dvl_deeponet.run -m hparams_search=deeponet_optuna [hydra.sweeper.n_trials=50]
# Each trial is a full training (trainer.max_epochs, 100 like the paper); every one is an MLflow run tagged
# search=deeponet_optuna-I-S1, and Hydra writes the best parameters to <sweep dir>/optimization_results.yaml.
# The study is kept in hparams_search.storage: rerunning the same command continues it (n_trials more
# trials; the best is over all of them). A study is one search space and one setting of everything else:
# give it another name (search=...) when changing anything but n_trials, or a new file (hparams_search.storage=...).
defaults:
  - override /variant: I
  - override /split: S1
  - override /model: deeponet
  - override /hydra/sweeper: optuna

search: deeponet_optuna-${variant.name}-${split.name}   # MLflow tag of every trial, and the Optuna study name
hparams_search:
  storage: multirun/optuna/${search}.json   # the study file, relative to the launching directory

model:
  optimizer:
    weight_decay: 1.0e-2    # AdamW's default, made a key so that the search can set it

hydra:
  callbacks:
    non_finite_fails:       # a NaN/inf validation score (diverged training) is a FAIL trial, never the best
      _target_: dvl_deeponet.training.search.FailNonFinite
  sweeper:
    sampler:
      _target_: dvl_deeponet.training.search.ResumableTPESampler   # TPE; trial k's random draws come from (seed, k)
      seed: 0
      n_startup_trials: 10  # random trials before TPE models the results
    direction: minimize
    study_name: ${search}
    storage:
      _target_: dvl_deeponet.training.search.JsonStorage   # optuna 2.10's sqlite storage fails with SQLAlchemy 2
      path: ${hparams_search.storage}
    # 50 trials of 100 epochs: 10 random start-up trials, then 40 guided by TPE. Run one after another
    # (n_jobs: 1) TPE learns from every result; raise n_jobs with a parallel launcher (hydra/launcher=slurm).
    n_trials: 50
    n_jobs: 1
    # A failed trial (an exception, a non-finite score) is recorded as FAIL and the search goes on; a
    # configuration or data error still stops it (the task exits), and so does the end of a search with no
    # complete trial. With n_jobs: 1 every batch is one trial, so any rate below 1 would stop at the first FAIL.
    max_failure_rate: 1.0
    params:
      model.optimizer.lr: tag(log, interval(1e-4, 1e-2))
      model.optimizer.weight_decay: tag(log, interval(1e-6, 1e-1))
      data.window: int(interval(2, 20))             # W <= data.eval_from + 1 = 20
      model.estimator.branch_channels: choice([16,32,32], [32,64,64], [64,128,128])
      model.estimator.trunk_hidden: choice([32,64], [64,128], [128,256])
      model.estimator.p: choice(64, 128, 256)
      model.loss.lambda_ls: interval(0.0, 1.0)
