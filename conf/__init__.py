"""The Hydra configs, installed as the package dvl_deeponet.conf; CONFIG_DIR is their search path."""

CONFIG_MODULE = "dvl_deeponet.conf"
CONFIG_DIR = f"pkg://{CONFIG_MODULE}"  # pkg://: found wherever the package is installed, not beside a source tree
