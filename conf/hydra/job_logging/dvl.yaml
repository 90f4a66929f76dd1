# Logging of a run: plain messages on the console, timestamped ones in the run folder's run.log.
# Lightning's and MLflow's loggers write to both (they keep their own handlers otherwise); the dependencies'
# tips and Lightning's lines that the config already says are filtered out (dvl_deeponet.cli.noise.DependencyNoise).
version: 1
formatters:
  plain:
    format: '%(message)s'
  timed:
    format: '[%(asctime)s][%(name)s][%(levelname)s] %(message)s'
filters:
  no_noise:
    (): dvl_deeponet.cli.noise.DependencyNoise
handlers:
  console:
    class: logging.StreamHandler
    formatter: plain
    filters: [no_noise]
    stream: ext://sys.stdout
  file:
    class: logging.FileHandler
    formatter: timed
    filters: [no_noise]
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
  alembic:   # the schema migrations of a new SQLite store, some sixty lines: MLflow says it creates the tables
    level: WARNING
  matplotlib.font_manager:   # "Matplotlib is building the font cache": once per machine, no news on the run
    level: ERROR
disable_existing_loggers: false
