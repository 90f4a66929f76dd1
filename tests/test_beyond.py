"""Beyond the paper: the Kalman filter and residual estimators through the entry point, and the beyond study."""

from __future__ import annotations

import torch
import yaml
from helpers import only_run, runs_in
from mlflow.artifacts import download_artifacts
from test_models import fake_batch  # tests/ is on sys.path (pytest rootdir-less test modules)

from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.models.deeponet import DeepONet
from dvl_deeponet.models.least_squares import LeastSquares
from dvl_deeponet.models.residual import Residual


def test_residual_adds_a_learned_correction_to_the_physics_estimate():
    batch = fake_batch(d=10, w=4)
    network, physics = DeepONet(10, 4), LeastSquares()
    residual = Residual(network, physics)
    torch.testing.assert_close(residual(batch), physics(batch) + network(batch))
    assert residual.variants == ("I", "II") and residual.name == "deeponet+ls"
    assert all(name.startswith("network.") for name, p in residual.named_parameters() if p.requires_grad)


def test_kalman_filter_run_is_tuned_on_validation_and_logs_its_choice(run_cli):
    code, uri = run_cli("model=kf", "variant=III")
    assert code == 0
    run = only_run(uri)
    assert run.info.run_name == "III-kf-S1-W20-s0-drift_draws=1" and run.info.status == "FINISHED"
    config = yaml.safe_load(open(download_artifacts(run_id=run.info.run_id, artifact_path="config.yaml",
                                                    tracking_uri=uri)))
    assert config["model"]["estimator"]["process_noise"] == 0.05  # conf/model/kf.yaml: the config is the input
    q = float(run.data.params["fitted/q"])  # what it chose, logged once; its checkpoint holds it
    assert q in config["model"]["estimator"]["grid"]
    assert TrainedEstimator.from_run(run.info.run_id, uri).estimator.process_noise == q
    assert run.data.metrics["test/vrmse"] < 0.2


def test_beyond_study_skips_what_an_estimator_cannot_serve(run_cli, capsys):
    code, uri = run_cli("-m", "experiment=beyond", "seeds=1", "variant=III", "split=S1",
                        "model=ls,deeponet_kf,cnn_kf_aug", epochs=1)
    assert code == 0
    assert "III-ls-S1-W2-s0: skipped, model=ls cannot serve variant=III" in capsys.readouterr().out
    runs = runs_in(uri, jobs_only=True)
    # Vanilla-CNN serves III in residual form on the Kalman filter, which takes any number of beams.
    assert {r.info.run_name for r in runs} == {"III-deeponet-kf-S1-W10-s0-max_epochs=1-drift_draws=1",
                                               "III-cnn-kf-aug-S1-W10-s0-max_epochs=1-drift_draws=1"}
    assert {r.data.tags["study"] for r in runs} == {"beyond"}
