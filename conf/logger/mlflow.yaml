# The run's record: one MLflow run per training (dvl_deeponet.tracking.logger.RunLogger).
# Every run needs it; more Lightning loggers go beside it, e.g. `logger=[mlflow,csv]`.
mlflow:
  _target_: dvl_deeponet.tracking.logger.RunLogger
  tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,null}   # null: MLflow's default store (MLflow 3: sqlite:///mlflow.db here)
  experiment_name: dvl-deeponet
  run_name: ${variant.name}-${model.name}-${split.name}-W${data.window}-s${seed}
