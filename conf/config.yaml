# Defaults of one run: DVL-DeepONet-I on split S1, tracked in MLflow. Override any key on the command line,
# e.g. `python -m dvl_deeponet.run variant=III split=S2 data.window=10`.
defaults:
  - /schema/run@_here_   # the run-level keys below and their types (dvl_deeponet/schema.py)
  - _self_           # first, so that the groups below (and an experiment) override these values
  - data: akit
  - variant: I
  - split: S1
  - model: deeponet
  - safeguard: null        # safeguard=gate: a learned estimator behind the Kalman filter's gate (conf/safeguard/)
  - uncertainty: null      # uncertainty=head: a learned estimator with a variance head (conf/uncertainty/)
  - module: velocity       # the LightningModule: loss weights, optimizer, beam geometry (conf/module/)
  - trainer: default
  - callbacks: default     # best and last checkpoints, seeding; e.g. callbacks=early_stopping
  - logger: mlflow         # the MLflow run; more loggers beside it: logger=[mlflow,csv]
  - experiment: null
  - protocol: ours         # protocol=authors: the released notebooks' protocol (conf/protocol/authors.yaml); after
                           # the experiment, so that e.g. experiment=window_ablation protocol=authors trains theirs
  - ablation: null         # ablation=<switch>: one of protocol=authors' settings back to this project's (conf/ablation/)
  - hparams_search: null   # a hyper-parameter search (conf/hparams_search/*), run with -m
  - override hydra/job_logging: dvl   # plain console, run.log in the run folder, no dependency tips
  - override hydra/hydra_logging: dvl # Hydra's own, without matplotlib's font-cache line
  - override hydra/help: dvl          # --help: what the command does and its main options

seed: 0          # weights and mini-batch order; the noise seed is data.noise.seed
study: single    # MLflow tag that groups the runs of one study (set by conf/experiment/*)
search: null     # MLflow tag naming the hyper-parameter search a run is a trial of (set by conf/hparams_search/*)
seeds: 5         # a study sweeps seed = 0 .. seeds-1
members: 1       # train seeds seed .. seed+members-1 in this process: as one vectorized model where the estimator
                 # allows it (dvl_deeponet/members.py), else one after another; each seed is its own MLflow run
ckpt_path: null  # resume an interrupted training from its outputs/.../checkpoints/last.ckpt (saved every epoch);
                 # give the same overrides (trainer.max_epochs may grow); checkpoints go on into that folder
threads: 1       # torch CPU threads: these models are too small to gain from more, and parallel runs need cores
flush_denormal: true  # CPU floats below 1.2e-38 computed as zero (torch.set_flush_denormal): Adam's moments of a weight
                      # whose gradient stays zero (BeamsNetV1's dead ReLUs) decay into denormals, ~1.8x slower steps

hydra:
  callbacks:
    output_folder:   # first: refuses an earlier run's folder (and one it cannot write) before Hydra writes into it
      _target_: dvl_deeponet.cli.edge.OutputFolder
    sweep_run:   # a multirun is one MLflow parent run with its jobs as child runs; a table of them at the end
      _target_: dvl_deeponet.tracking.sweep.SweepRun
  job:
    chdir: false
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}-${oc.select:logger.mlflow.run_name,run}-pid${pid:}  # ${pid:} (conf/__init__.py): runs of one second differ
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}-pid${pid:}  # the launcher's pid, seen by its jobs too (sweep_id)
    subdir: ${hydra:job.num}-${oc.select:logger.mlflow.run_name,run}
