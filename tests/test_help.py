"""`--help` of the Hydra commands comes from the config package (cli.help) and is, byte for byte, what Hydra's own
help prints after composing the config: the template, and every config group with its options."""

from __future__ import annotations

import sys

import pytest

from dvl_deeponet import run
from dvl_deeponet.cli.edge import run_entry
from dvl_deeponet.cli.help import answered_help, help_text
from dvl_deeponet.report import command


@pytest.mark.parametrize(("config_name", "task", "groups"),
                         [("config", run.task, True), ("report", command.task, False)])
def test_the_help_is_what_hydra_prints(config_name, task, groups, capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["prog", "--help"])
    with pytest.raises(SystemExit) as done:  # Hydra's own --help: the config composed, its groups listed by its loader
        run_entry(task)
    assert done.value.code == 0
    hydra = capsys.readouterr().out
    # run's help lists the groups: a packaged group, a nested one and a ConfigStore one (report's lists none)
    assert groups == all(line in hydra for line in ("\nmodel: ", "\nmodel/physics: ", "\nschema/data: akit\n"))
    assert answered_help(config_name, ["--help"]) and capsys.readouterr().out == hydra
    assert help_text(config_name) + "\n" == hydra


@pytest.mark.parametrize("argv", [["--help", "model=ls"], ["--hydra-help"], ["--cfg", "job"], [], ["-h", "-m"]])
def test_anything_beside_help_is_left_to_hydra(argv, capsys):
    assert not answered_help("config", argv) and capsys.readouterr().out == ""
