"""A run's config read back as data: bounded in size and depth, its interpolations never run in the reader's place.

A config logged to a store was resolved when it was logged (`OmegaConf.to_yaml(cfg, resolve=True)`), so it holds no
interpolation; one that does was written by someone else, and resolving it would evaluate resolvers (`oc.env` reads
the reader's secrets) or expand chained references (`b: ${a}${a}`, doubling per line) in the reader's process. So:

- `stored=True` (a store's config.yaml, the MLflow model's): any `${` is refused;
- `stored=False` (the user's own Hydra output, `.hydra/config.yaml`): references to other keys and the resolvers
  Hydra's own configs use (`oc.select`, `oc.env`) are resolved, after their expanded size is bounded; any other
  resolver is refused.

Either way the file's bytes, its number of nodes (YAML aliases counted each time they are used) and its depth are
bounded before OmegaConf sees it.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf

from ..errors import ConfigError

MAX_BYTES = 1 << 20  # a run's config is ~10 kB
MAX_NODES = 20_000  # keys, list items and values, aliases expanded (a run's config has ~400)
MAX_DEPTH = 32  # a run's config nests 5 deep
MAX_RESOLVED = 1 << 20  # characters the interpolations of a local config may expand to
INTERPOLATION = re.compile(r"\$\{([^${}]*)\}")  # innermost first: OmegaConf nests them
RESOLVERS = ("oc.select", "oc.env")  # what Hydra's own configs use; a value, never code
REQUIRED = ("data", "model", "variant")


def read_config(path: str | Path, option: str, stored: bool) -> DictConfig:
    """The config at `path` (the option `option` named it), as a resolved DictConfig standing alone.

    Args:
        path: a config.yaml: a store's (resolved when logged) or a run's `.hydra/config.yaml`.
        option: what messages call it, e.g. `config=...` or `run_id=...`.
        stored: whether it came from a store (an interpolation is then refused).

    Returns:
        The config with every interpolation resolved, without the loggers beside MLflow (they say where the training
        process wrote, e.g. `${hydra:runtime.output_dir}`).

    Raises:
        ConfigError: naming the file and what is wrong: missing, too large, not YAML, not a run's config, too many
            nodes or too deep, or an interpolation refused (any, for a stored config) or unresolvable.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{option}: no such file (expected the run's config.yaml)")
    size = path.stat().st_size
    if size > MAX_BYTES:
        raise ConfigError(f"{option}: {size} bytes, expected a run's config.yaml of at most {MAX_BYTES} bytes")
    try:
        tree = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError, OSError) as err:
        raise ConfigError(f"{option}: not a readable YAML config ({type(err).__name__}: "
                          f"{str(err).splitlines()[0] if str(err) else ''})") from None
    if not isinstance(tree, dict) or not set(REQUIRED) <= set(tree):
        raise ConfigError(f"{option}: expected a dvl_deeponet run config with {', '.join(REQUIRED)}")
    check_shape(tree, option)
    loggers = tree.get("logger")
    if isinstance(loggers, dict):  # written by the training process about itself; what inference reads is mlflow's
        tree["logger"] = {k: v for k, v in loggers.items() if k == "mlflow"}
    check_interpolations(tree, option, stored)
    try:
        return OmegaConf.create(OmegaConf.to_container(OmegaConf.create(tree), resolve=True))
    except Exception as err:  # e.g. a reference to a key that is not there
        raise ConfigError(f"{option}: cannot resolve its interpolations ({type(err).__name__}: "
                          f"{str(err).splitlines()[0]})") from None


def check_shape(tree, option: str) -> None:
    """Stop on a tree too large or too deep to be a run's config, counted before anything copies it.

    Args:
        tree: the YAML file's contents as plain dicts and lists.
        option: what messages call the file.

    Raises:
        ConfigError: more than MAX_NODES nodes (each use of a YAML alias counted), deeper than MAX_DEPTH, or a key
            that is not text.
    """
    count = 0
    stack = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise ConfigError(f"{option}: more than {MAX_NODES} keys and values (YAML aliases counted each time "
                              "used), expected a run's config")
        if depth > MAX_DEPTH:
            raise ConfigError(f"{option}: nested deeper than {MAX_DEPTH} levels, expected a run's config")
        if isinstance(node, dict):
            if bad := next((k for k in node if not isinstance(k, str)), None):
                raise ConfigError(f"{option}: the key {bad!r} is not text, expected a run's config")
            stack.extend((value, depth + 1) for value in node.values())
        elif isinstance(node, list):
            stack.extend((value, depth + 1) for value in node)


def leaves(tree, path: str = ""):
    """(dotted key, value) of every text value of the tree.

    Args:
        tree: plain dicts and lists.
        path: the dotted key of `tree` itself ('' at the root); list items get `[i]`.

    Yields:
        (dotted key, text) of every str leaf.
    """
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from leaves(value, f"{path}.{key}" if path else key)
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            yield from leaves(value, f"{path}[{i}]")
    elif isinstance(tree, str):
        yield path, tree


def check_interpolations(tree: dict, option: str, stored: bool) -> None:
    """Check a config's interpolations: a stored config holds none, a local one only references and RESOLVERS.

    A local config's interpolations may expand to at most MAX_RESOLVED characters (a reference's size is its
    target's, counted once per use), measured without resolving them.

    Args:
        tree: the config as plain dicts and lists.
        option: what messages call the file.
        stored: whether it came from a store (then any `${` is refused).

    Raises:
        ConfigError: an interpolation in a stored config; in a local one, a nested interpolation, a resolver not
            in RESOLVERS, a reference to itself or to a key not there, or an expansion beyond MAX_RESOLVED.
    """
    found = [(key, value) for key, value in leaves(tree) if "${" in value]
    if not found:
        return
    if stored:
        key, value = found[0]
        raise ConfigError(f"{option}: {key}={value[:80]!r} is an interpolation, but a logged config was resolved when "
                          "it was logged (interpolations in a store are not evaluated); refusing it")
    sizes: dict[str, int] = {}

    def size(key: str, value, seen: tuple[str, ...]) -> int:
        if key in sizes:
            return sizes[key]
        if key in seen:
            raise ConfigError(f"{option}: {key} refers to itself through its interpolations")
        if isinstance(value, dict):
            total = sum(len(k) + size(f"{key}.{k}", v, (*seen, key)) for k, v in value.items())
        elif isinstance(value, list):
            total = sum(size(f"{key}[{i}]", v, (*seen, key)) for i, v in enumerate(value))
        elif isinstance(value, str):
            total = expanded(key, value, (*seen, key))
        else:
            total = len(str(value))
        if total > MAX_RESOLVED:
            raise ConfigError(f"{option}: {key} expands to more than {MAX_RESOLVED} characters through its "
                              "interpolations, expected a run's config")
        sizes[key] = total
        return total

    def expanded(key: str, text: str, seen: tuple[str, ...]) -> int:
        rest = INTERPOLATION.sub("", text)
        if "${" in rest:  # an interpolation inside another: its name or key would be known only once resolved
            raise ConfigError(f"{option}: {key}={text[:80]!r} nests interpolations, expected references and "
                              f"{', '.join(RESOLVERS)} of plain keys")
        total = len(rest)
        for body in INTERPOLATION.findall(text):
            name, resolver, args = body.partition(":")
            if not resolver:  # ${a.b}: a reference
                total += size(name, lookup(tree, name, option, key), seen)
            elif name == "oc.select":
                target = args.split(",", 1)[0].strip()
                total += size(target, lookup(tree, target, option, key, missing_ok=True), seen)
            elif name == "oc.env":
                total += len(os.environ.get(args.split(",", 1)[0].strip(), args))
            else:
                raise ConfigError(f"{option}: {key}={text[:80]!r} uses the resolver {name}, expected references "
                                  f"and {', '.join(RESOLVERS)} only")
        return total

    for key, value in found:
        size(key, value, ())


def lookup(tree: dict, dotted: str, option: str, where: str, missing_ok: bool = False):
    """The value at `dotted` (a.b.c) of the tree.

    Args:
        tree: the config as plain dicts and lists.
        dotted: the dotted key to look up.
        option: what messages call the file.
        where: the key whose interpolation refers to `dotted`, for the message.
        missing_ok: return '' for a key that is not there (oc.select's default) instead of refusing it.

    Returns:
        The value (a subtree or a leaf), or '' for a missing key with `missing_ok`.

    Raises:
        ConfigError: `dotted` is not in the tree and not `missing_ok`.
    """
    node = tree
    for part in dotted.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif missing_ok:
            return ""
        else:
            raise ConfigError(f"{option}: {where} refers to {dotted}, which is not in the config")
    return node
