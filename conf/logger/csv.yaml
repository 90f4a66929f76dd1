# Lightning's CSV logger beside MLflow: `logger=[mlflow,csv]` also writes the metrics to csv/metrics.csv
# in the run's folder.
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${hydra:runtime.output_dir}
  name: csv
  version: ""
