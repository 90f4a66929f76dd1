# Parallel sweeps on Ray: `python -m dvl_deeponet.run -m experiment=noise_resilient hydra/launcher=ray`.
# Hydra's Ray launcher (hydra-ray-launcher). By default a fresh local Ray instance that uses every core of this
# machine and stops when the multirun ends. One CPU per job, as these models need no more (threads: 1).
#
# On a running Ray cluster (set up with `ray start` on its machines), give its address:
#   ... hydra/launcher=ray hydra.launcher.ray.init.address=auto               # a cluster this machine is part of
#   ... hydra/launcher=ray hydra.launcher.ray.init.address=ray://HEAD:10001   # Ray Client, from outside it
# The nodes then need this package installed and the data under data.root. Point the runs at a tracking server
# they all reach (`make server HOST=0.0.0.0`, then logger.mlflow.tracking_uri=http://THIS_HOST:5000), not a SQLite file,
# and give hydra.sweep.dir an absolute path on a shared file system.
#
# Each job's output comes through prefixed with `(_run_job pid=...)`; RAY_DEDUP_LOGS=0 in the environment keeps
# Ray from merging similar lines of different jobs. A failing job makes the multirun fail (exit code 1).
#
# The file has the name of the plugin's own config (hydra/launcher/ray), so it replaces it: the target is
# spelled out here, and Hydra warns that it checks this file against the plugin's schema of the same name.
_target_: hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher
ray:
  init:                   # ray.init(...)
    address: local        # local: always a new instance, never one that someone else started on this machine
    num_cpus: null        # null: every core Ray sees (cgroup limits included); must stay null on a cluster
    object_store_memory: null  # null: Ray's default; must stay null on a cluster (the plugin would set 75 MB)
    include_dashboard: false   # no dashboard web server: a quicker start and no open port
    logging_level: warning     # Ray's own messages: warnings and errors only
    log_to_driver: true   # the jobs' stdout and stderr on this console
  remote:                 # ray.remote(...) of every job
    num_cpus: 1
    max_retries: 0        # a job that dies is not started again: its MLflow run (and its output) would repeat
