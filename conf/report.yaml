# The report: MLflow runs of the paper's studies -> its tables (4, 5, 6, 8) and figures (3-6), each row
# flagged where its runs depart from the paper's setup (dvl_deeponet/report/paper_setup.yaml).
#   python -m dvl_deeponet.report study=noise_resilient      # or study=all
defaults:
  - _self_
  - override hydra/job_logging: disabled     # a report writes its tables, not a log file
  - override hydra/hydra_logging: disabled
  - override hydra/help: report              # --help: what the report does and its options

study: all        # one study of dvl_deeponet/report/studies/ (noise_resilient, dvl_only, beam_recovery,
                  # window_ablation, cross_validation, beyond, ...), or all: every one with runs
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,null}   # null: MLflow's default store (sqlite:///mlflow.db here)
experiment_name: dvl-deeponet
out_dir: reports  # tables and figures go to OUT_DIR/<study>/ and OUT_DIR/figures/
sweep: latest     # latest: per study the runs of its newest sweep_id; all: every FINISHED run; or one sweep_id
select: vrmse     # the validation pick (loto, beyond): vrmse: lowest mean validation VRMSE; drift: lowest mean
                  # validation drift ÷ LS; both: lowest validation VRMSE among those drifting at most as far as
                  # full-beam LS on the same validation draws; calibrated: as both, among the estimators with a
                  # covariance whose validation 95.4 % coverage is within 5 points of it (dvl_deeponet/report/nav.py)
data_root: ${oc.env:DVL_DEEPONET_DATA,null}        # for the trajectory maps; null: the data module's default
cache_dir: null   # parse cache of the maps' trajectories (null: the default, as data.cache_dir)

hydra:
  output_subdir: null   # no .hydra/ folder
  run:
    dir: .              # no outputs/DATE/ folder either
  job:
    chdir: false
