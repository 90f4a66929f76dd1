"""The Hydra configs, installed as the package dvl_deeponet.conf; CONFIG_DIR is their search path."""

import os

from omegaconf import OmegaConf

CONFIG_MODULE = "dvl_deeponet.conf"
CONFIG_DIR = f"pkg://{CONFIG_MODULE}"  # pkg://: found wherever the package is installed, not beside a source tree

# ${pid:} in hydra.run.dir and hydra.sweep.dir keeps apart the folders of runs started in the same second.
# Cached like Hydra's ${now:}: the jobs of a multirun (joblib, Ray, submitit workers) get the launcher's
# value, since Hydra copies the resolver cache of the launcher's config into theirs (load_sweep_config).
OmegaConf.register_new_resolver("pid", os.getpid, use_cache=True, replace=True)

