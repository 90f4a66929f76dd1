# `python -m dvl_deeponet.report --help`: what the report does and its options (conf/report.yaml); not the
# run's config groups, which it does not read. Hydra's template (hydra.cc, "Customizing Application's help").
app_name: dvl_deeponet.report
header: |-
  python -m dvl_deeponet.report [KEY=VALUE ...]     (also: dvl-report)

  Reads the MLflow runs of the paper's studies (python -m dvl_deeponet.run -m experiment=STUDY) and writes their
  tables (Markdown, CSV, LaTeX; mean ± std over seeds, the paper's value beside each) and figures, each row
  flagged where its runs depart from the paper's setup; logs them as one report-STUDY run in MLflow.
footer: |-
  More: docs/guide.md ("Studies and the report"), experiments/README.md (the studies);
  every key and its value: python -m dvl_deeponet.report --cfg job [OVERRIDES]
template: |-
  ${hydra.help.header}

  == Options ==
    study=all                     one study (noise_resilient, dvl_only, beam_recovery, window_ablation,
                                  cross_validation, beyond, loto, protocols, ...), or all: every one with runs
    tracking_uri=URI              the MLflow store the runs are in (default: MLflow's, sqlite:///mlflow.db here)
    experiment_name=dvl-deeponet  the experiment of the runs
    out_dir=reports               tables and figures go to OUT_DIR/STUDY/ and OUT_DIR/figures/
    sweep=latest                  per study its newest sweep; all: every FINISHED run; or one sweep_id
    select=vrmse|drift|both       the validation pick of loto and beyond (docs/results.md, "Navigation")
    data_root=DIR                 the A-KIT data, for the trajectory maps (default $$DVL_DEEPONET_DATA)

  e.g.  python -m dvl_deeponet.report study=noise_resilient

  ${hydra.help.footer}
