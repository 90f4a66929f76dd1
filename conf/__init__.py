"""The Hydra configs, installed as the package dvl_deeponet.conf; CONFIG_DIR is their search path."""

import os

from omegaconf import ListConfig, OmegaConf

from dvl_deeponet.config.schema import register

CONFIG_MODULE = "dvl_deeponet.conf"
CONFIG_DIR = f"pkg://{CONFIG_MODULE}"  # pkg://: found wherever the package is installed, not beside a source tree

# ${pid:} in hydra.run.dir and hydra.sweep.dir keeps apart the folders of runs started in the same second.
# Cached like Hydra's ${now:}: the jobs of a multirun (joblib, Ray, submitit workers) get the launcher's
# value, since Hydra copies the resolver cache of the launcher's config into theirs (load_sweep_config).
OmegaConf.register_new_resolver("pid", os.getpid, use_cache=True, replace=True)


# Leave-one-trajectory-out (conf/split/loto.yaml) over A-KIT's 13 trajectories (data.akit.N_TRAJECTORIES; not
# imported: loading the configs needs neither numpy nor the data layer). Validation on the two trajectories
# before the test one, cyclically, as the paper's Table 7 places it (S2: test 2, 3, validation 13, 1).
LOTO_TRAJECTORIES = 13
LOTO_VALIDATION = 2


def loto_split(fold, subset: str) -> ListConfig:
    """The train, val or test trajectories of LOTO fold `fold` (1..13): test [fold], val the two before it
    cyclically, train the other ten; [] for a fold outside 1..13, which the data module refuses naming split.fold."""
    if not isinstance(fold, int) or isinstance(fold, bool) or not 1 <= fold <= LOTO_TRAJECTORIES:
        return ListConfig([])  # no error here: OmegaConf would wrap it in an interpolation traceback
    before = [(fold - 1 - k) % LOTO_TRAJECTORIES + 1 for k in range(1, LOTO_VALIDATION + 1)]
    parts = {"test": [fold], "val": sorted(before),
             "train": [i for i in range(1, LOTO_TRAJECTORIES + 1) if i not in (fold, *before)]}
    return ListConfig(parts[subset])  # a node, not a list: Hydra's instantiate resolves the config in place


OmegaConf.register_new_resolver("loto", loto_split, replace=True)

register()  # the schemas of conf/config.yaml, data/, split/ and variant/ (dvl_deeponet/schema.py)
