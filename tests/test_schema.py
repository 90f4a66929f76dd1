"""The config groups' schemas (dvl_deeponet/schema.py): Hydra refuses a wrong type or an unknown key in one `error:`
line naming the option, and the composed values (and their order) are those of the yaml files."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from helpers import assert_clean_failure
from hydra.errors import HydraException
from omegaconf import OmegaConf

from dvl_deeponet.cli.messages import user_message
from dvl_deeponet.config import schema
from dvl_deeponet.errors import ConfigError

CONF = Path(__file__).resolve().parents[1] / "conf"


# A value its schema's type refuses: Hydra's composition error, read by entry.type_message.
WRONG_TYPES = [
    (["data.window=abc"], "data.window=abc: expected a whole number (Value 'abc' of type 'str' could not be converted"),
    (["data.window=2.5"], "data.window=2.5: expected a whole number"),
    (["data.window=null"], "data.window=null: expected a value (it may not be null)"),
    (["data.noise.sigma=abc"], "data.noise.sigma=abc: expected a number"),
    (["data.noise.resample_train=maybe"], "data.noise.resample_train=maybe: expected true or false"),
    (["data.noise=5"], "data.noise=5: expected a group of options (set one of its keys, data.noise.KEY=value)"),
    (["data.checks.max_gap_s.DVL=abc"], "data.checks.max_gap_s.DVL=abc: expected a number"),
    (["data.attitude.align=maybe"], "data.attitude.align=maybe: expected true or false"),
    (["split.train=5"], "split.train=5: expected a list, e.g. [1,2]"),
    (["split.test=[a]"], "split.test=[a]: expected a whole number"),
    (["split=loto", "split.fold=x"], "split.fold=x: expected a whole number"),
    (["variant.use_imu=maybe"], "variant.use_imu=maybe: expected true or false"),
    (["seed=x"], "seed=x: expected a whole number"),
    (["seeds=1.5"], "seeds=1.5: expected a whole number"),
    (["flush_denormal=maybe"], "flush_denormal=maybe: expected true or false"),
]


def composition_error(compose_cfg, *overrides: str) -> str:
    """The one line entry.user_message makes of Hydra's composition error for `overrides`."""
    with pytest.raises(HydraException) as err:
        compose_cfg(*overrides)
    return user_message(err.value)


@pytest.mark.parametrize(("overrides", "message"), WRONG_TYPES, ids=[o[-1] for o, _ in WRONG_TYPES])
def test_a_wrong_type_is_refused_naming_the_option(compose_cfg, overrides, message):
    assert composition_error(compose_cfg, *overrides).startswith(message)


# A key no schema has: Hydra refuses it as an override; given as a new key (+), checks.check_config does (by
# schema.check_keys, from the schema's fields) before any data is read.
UNKNOWN_KEYS = [
    ("+data.noise.sigma_dvl=0.1", "data.noise.sigma_dvl: unknown option, expected one of scale, bias, sigma, seed, "
                                  "resample_train"),
    ("+data.outage.evry=2", "data.outage.evry: unknown option, expected one of every, max_missing"),
    ("+data.checks.ranges.accel=5", "data.checks.ranges.accel: unknown option, expected one of acc, gyro,"),
    ("+data.checks.limits={}", "data.checks.limits: unknown option, expected one of max_gap_s, ranges"),
    ("+data.windows=3", "data.windows: unknown option, expected one of _target_, root, split, window,"),
    ("+variant.imu=true", "variant.imu: unknown option, expected one of name, use_imu, partial_beams, branch_dim"),
    ("+split.folds=3", "split.folds: unknown option, expected one of name, train, val, test"),
]


@pytest.mark.parametrize(("override", "message"), UNKNOWN_KEYS, ids=[o for o, _ in UNKNOWN_KEYS])
def test_a_new_key_in_a_schema_node_is_refused_naming_it(compose_cfg, override, message):
    cfg = compose_cfg(override)  # Hydra adds a + key even to a typed node
    with pytest.raises(ConfigError) as err:
        schema.check_keys(cfg)
    assert str(err.value).startswith(message)


def test_unknown_keys_without_plus_are_hydras_to_refuse(compose_cfg):
    assert composition_error(compose_cfg, "data.noise.sigmaa=1").startswith(
        "data.noise.sigmaa: no such option; check its spelling (--cfg job lists every option), or add it as a new "
        "key with +data.noise.sigmaa=1")
    assert composition_error(compose_cfg, "split.fold=3").startswith("split.fold: no such option")  # loto's only


@pytest.mark.parametrize(("override", "message"), [
    ("data.window=abc", "data.window=abc: expected a whole number"),
    ("+data.noise.sigma_dvl=0.1", "data.noise.sigma_dvl: unknown option, expected one of scale, bias, sigma"),
])
def test_the_command_says_it_in_one_line_before_reading_data(run_cli, tmp_path, capsys, override, message):
    code, uri = run_cli(override, f"data.root={tmp_path}/no-data")  # refused before the missing data is noticed
    assert_clean_failure(code, uri, capsys, message)  # exit 2, one error: line, no MLflow run


def test_new_keys_outside_the_schemas_are_still_added(compose_cfg):
    cfg = compose_cfg("+note=hello", "+model.estimator.extra=1", "+callbacks.best.verbose=true")
    schema.check_keys(cfg)  # the root, the model and the callbacks have no schema: a new key is theirs to take
    assert cfg.note == "hello" and cfg.model.estimator.extra == 1 and cfg.callbacks.best.verbose is True


def yaml_values(path: Path) -> dict:
    """A config file's own values, without its defaults list."""
    values = yaml.safe_load(path.read_text())
    values.pop("defaults", None)
    return values


GROUPS = [("data", "akit", schema.AkitDataConfig), *(("split", s, schema.SplitConfig) for s in ("S1", "S2", "S3")),
          ("split", "loto", schema.LotoSplitConfig),
          *(("variant", v, schema.VariantConfig) for v in ("I", "II", "III"))]


@pytest.mark.parametrize(("group", "option", "node"), GROUPS, ids=[f"{g}={o}" for g, o, _ in GROUPS])
def test_each_option_is_typed_and_keeps_its_yaml_values_in_order(compose_cfg, group, option, node):
    cfg = compose_cfg(f"{group}={option}")
    assert OmegaConf.get_type(cfg[group]) is node
    composed = OmegaConf.to_container(cfg[group])  # unresolved: interpolations as written
    own = yaml_values(CONF / group / f"{option}.yaml")
    if group == "data":  # the test's data.root and data.cache_dir
        composed |= {"root": own["root"], "cache_dir": own["cache_dir"]}
    assert list(composed) == list(own) and composed == own  # same keys, order and values: the logged config too


def test_run_level_keys_are_typed_and_keep_their_values(compose_cfg):
    cfg = compose_cfg()
    assert OmegaConf.get_type(cfg) is schema.RunConfig
    own = yaml_values(CONF / "config.yaml")
    own.pop("hydra")
    keys = [k for k in cfg if k != "hydra"]  # compose_cfg returns Hydra's node too
    assert keys[: len(own)] == list(own) and {k: cfg[k] for k in own} == own


def test_the_schemas_are_no_option_of_a_group(compose_cfg):
    from hydra.core.config_store import ConfigStore

    groups = ConfigStore.instance().repo
    assert set(groups[schema.SCHEMA_GROUP]) == {"run.yaml", "split", "variant.yaml", "data"}
    assert not any(name.startswith("schema") for name in (groups.get("split") or {}))


def test_interpolations_keep_resolving(compose_cfg):
    cfg = compose_cfg("split=loto", "split.fold=9", "variant=III")
    assert cfg.data.split.test == [9] and cfg.data.split.val == [7, 8] and cfg.data.split.name == "L9"
    assert cfg.data.partial_beams is True and cfg.module.drift_chunk == cfg.data.chunk
    assert compose_cfg("data.noise.sigma=${data.window}").data.noise.sigma == 2.0  # converted to the field's float
