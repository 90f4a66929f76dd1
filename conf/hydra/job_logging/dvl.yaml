# Logging of a run: plain messages on the console, timestamped ones in the run folder's run.log.
# Lightning's and MLflow's loggers write to both (they keep their own handlers otherwise); the
# dependencies' tips are filtered out (dvl_deeponet.console.DependencyTips).
version: 1
formatters:
  plain:
    format: '%(message)s'
  timed:
    format: '[%(asctime)s][%(name)s][%(levelname)s] %(message)s'
filters:
  no_tips:
    (): dvl_deeponet.console.DependencyTips
handlers:
  console:
    class: logging.StreamHandler
    formatter: plain
    filters: [no_tips]
    stream: ext://sys.stdout
  file:
    class: logging.FileHandler
    formatter: timed
    filters: [no_tips]
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
root:
  level: INFO
  handlers: [console, file]
loggers:
  lightning.pytorch:
    level: INFO
    handlers: [console, file]
    propagate: false
  mlflow:
    level: INFO
    handlers: [console, file]
    propagate: false
disable_existing_loggers: false
