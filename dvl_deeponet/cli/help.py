"""`--help` of the Hydra commands, written from the config package without composing a config.

Hydra's own `--help` lists the config groups by opening its config repository once per group, and each opening
deep-copies the whole ConfigStore (the schemas): ~0.7 s of a 1.1 s answer. The same text comes from listing the
packaged config folders and the ConfigStore once. `tests/test_help.py` holds it equal to what Hydra prints.
"""

from __future__ import annotations

import string
import sys
from pathlib import Path

import yaml
from hydra.core.config_store import ConfigStore
from hydra.core.object_type import ObjectType
from omegaconf import OmegaConf

from .. import conf

HELP_FLAGS = (["--help"], ["-h"])  # with anything else (an override, --hydra-help) Hydra answers


def answered_help(config_name: str, argv: list[str] | None = None) -> bool:
    """Print the command's help and return True when its arguments are only `--help` (or `-h`).

    Args:
        config_name: the command's primary config (config for run, report for the report).
        argv: the command's arguments (None: sys.argv[1:]).

    Returns:
        Whether the help was printed; False leaves the command to Hydra (also a template that needs a composed
        config: $CONFIG, $FLAGS_HELP or $HYDRA_CONFIG_GROUPS)."""
    if (sys.argv[1:] if argv is None else argv) not in HELP_FLAGS:
        return False
    text = help_text(config_name)
    if text is None:
        return False
    print(text)
    return True


def help_text(config_name: str) -> str | None:
    """The help Hydra prints for `config_name`: its hydra/help option's template, $APP_CONFIG_GROUPS filled in.

    Args:
        config_name: the primary config, whose defaults list selects the help (`override hydra/help: NAME`).

    Returns:
        The text; None when the template asks for more than the config groups."""
    folder = Path(conf.__file__).parent
    defaults = yaml.safe_load((folder / f"{config_name}.yaml").read_text()).get("defaults", [])
    [name] = [entry["override hydra/help"] for entry in defaults
              if isinstance(entry, dict) and "override hydra/help" in entry]
    node = OmegaConf.create({"hydra": {"help": OmegaConf.load(folder / "hydra" / "help" / f"{name}.yaml")}})
    try:
        return string.Template(node.hydra.help.template).substitute(APP_CONFIG_GROUPS=config_groups(folder))
    except KeyError:
        return None


def config_groups(folder: Path) -> str:
    """Hydra's $APP_CONFIG_GROUPS: a line `group: option, option, ...` per group but hydra's, sorted, each ended.

    Args:
        folder: the config package's folder (its YAML files, the primary configs at its top).

    Returns:
        The lines, from the folder's group folders and the ConfigStore's (the schemas)."""
    groups: dict[str, set[str]] = {}
    for path in folder.rglob("*.yaml"):
        group = path.parent.relative_to(folder).as_posix()
        if group != "." and group.split("/")[0] != "hydra":
            groups.setdefault(group, set()).add(path.stem)
    store = ConfigStore.instance()

    def walk(group: str) -> None:
        for name in store.list(group):
            path = f"{group}/{name}" if group else name
            if store.get_type(path) == ObjectType.GROUP:
                walk(path)
            elif group and group.split("/")[0] != "hydra":
                groups.setdefault(group, set()).add(name.removesuffix(".yaml"))

    walk("")
    return "".join(f"{group}: {', '.join(sorted(options))}\n" for group, options in sorted(groups.items()))
