"""Bad input through the entry point: one clear message, a non-zero exit, no MLflow run left behind."""

from __future__ import annotations

import shutil

from helpers import assert_clean_failure


def test_bad_data_file_stops_before_mlflow(run_cli, akit_root, tmp_path, capsys):
    root = tmp_path / "bad"
    shutil.copytree(akit_root, root, ignore=shutil.ignore_patterns("*.md", "*.tsv"))
    path = root / "Trajectory9" / "IMU_trajectory9.csv"
    lines = path.read_text().splitlines()
    lines[500] = lines[500].replace(lines[500].split(",")[3], "nan", 1)
    path.write_text("\n".join(lines) + "\n")
    code, uri = run_cli(f"data.root={root}", f"data.cache_dir={tmp_path}/cache")
    assert_clean_failure(code, uri, capsys, f"{path}: row 501, column 'ACC Z [m/s^2]': expected a finite number")


def test_missing_data_root(run_cli, tmp_path, capsys):
    code, uri = run_cli(f"data.root={tmp_path}/nowhere")
    assert_clean_failure(code, uri, capsys, f"data.root={tmp_path}/nowhere does not exist")


def test_least_squares_cannot_serve_partial_beams(run_cli, capsys):
    code, uri = run_cli("model=ls", "variant=III")
    assert_clean_failure(code, uri, capsys, "model=ls cannot serve variant=III")


def test_window_too_large(run_cli, capsys):
    code, uri = run_cli("data.window=25")
    assert_clean_failure(code, uri, capsys, "data.window=25 is larger than data.eval_from + 1 = 20")


def test_negative_loss_weight(run_cli, capsys):
    code, uri = run_cli("model.loss.lambda_ls=-0.1")
    assert_clean_failure(code, uri, capsys, "model.loss.lambda_ls=-0.1: expected a finite weight >= 0")
