# `python -m dvl_deeponet.run --help`: what the command does, its main options and config groups; not the whole
# config, which `--cfg job` prints. Hydra's template (hydra.cc, "Customizing Application's help"): it fills in
# $APP_CONFIG_GROUPS and $FLAGS_HELP; a literal dollar sign is written $$.
app_name: dvl_deeponet.run
header: |-
  python -m dvl_deeponet.run [KEY=VALUE ...]        (also: dvl-run)

  Trains one learned DVL velocity estimator (DVL-DeepONet-I on split S1 by default) on the A-KIT training
  trajectories, keeps the epoch with the lowest validation VRMSE, tests that checkpoint once on the test
  trajectories and logs it all as one MLflow run: config, curves, test metrics, predictions, checkpoint, model.
  Model-based estimators (model=ls, kf, ...) have no weights to train and take the same test path. The data is read from
  data.root ($$DVL_DEEPONET_DATA, else a per-user cache, downloaded when missing).
footer: |-
  More: docs/guide.md ("Common overrides", "What a run writes", "Studies and the report");
  the whole config, every key you can set: python -m dvl_deeponet.run --cfg job [OVERRIDES]
  Hydra's own flags (--multirun, --cfg, --info, ...): python -m dvl_deeponet.run --hydra-help
template: |-
  ${hydra.help.header}

  == Main options ==
    variant=I|II|III              IMU + DVL, DVL only, IMU + partial beams
    split=S1|S2|S3                the paper's cross-validation split (Table 7); split=loto split.fold=1..13
    model=NAME                    estimator: deeponet (default), ls, kf, cnn, beamsnet_v1, ... (list below)
    data.window=2                 epochs of history in the branch input
    trainer.max_epochs=100        training length; 0 scores the estimator as built
    seed=0                        weights and batch order (the noise seed is data.noise.seed)
    members=1                     seeds seed .. seed+members-1 in this process, each its own MLflow run
    callbacks=early_stopping      stop when val/vrmse stops improving (callbacks.early_stopping.patience=10)
    logger.mlflow.tracking_uri=URI  the MLflow store (default sqlite:///mlflow.db here), or an http:// server
    ckpt_path=.../last.ckpt       resume an interrupted training with the same overrides
    -m experiment=STUDY           one of the paper's studies as a multirun (seeds=5; hydra/launcher=joblib
                                  runs its jobs in parallel); -m hparams_search=deeponet_optuna: a search

  e.g.  python -m dvl_deeponet.run variant=III split=S2
        python -m dvl_deeponet.run model=ls
        python -m dvl_deeponet.run -m experiment=noise_resilient hydra/launcher=joblib

  == Config groups (GROUP=OPTION) ==
  $APP_CONFIG_GROUPS
  ${hydra.help.footer}
