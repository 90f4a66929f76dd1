"""Predict velocities of recorded trajectories with a trained run; one CSV, metrics against the DVL file.

    python -m dvl_deeponet.predict run_id=<id> input=<folder> output=<csv> [tracking_uri=...]
    python -m dvl_deeponet.predict run_id=<id>,<id>,... input=<folder> output=<csv>   # a seed ensemble
    python -m dvl_deeponet.predict ckpt=<path> [config=<config.yaml>] input=<folder> output=<csv>
    python -m dvl_deeponet.predict run_id=<id> input=<folder> output=<csv> cache_dir=<dir>
    python -m dvl_deeponet.predict run_id=<id> input=<folder> output=<csv> inputs=<json|csv>

`input` holds TrajectoryN folders in the A-KIT layout (DVL, IMU and GT files each). Beams are synthesised from the
recorded DVL velocity exactly as in the run (noise seeded by (data.noise.seed, N), the run's outages), so the CSV
for epochs k >= data.eval_from equals the run's test predictions on the same trajectory. The CSV has the columns of
test_predictions.csv (trajectory, t, v_true_x..z, v_pred_x..z in m/s, mask_beam1..4: 1 where the beam was measured,
0 missing; where the estimator reports a covariance, its six entries cov_xx, cov_xy, cov_xz, cov_yy, cov_yz, cov_zz
in (m/s)^2, recalibrated on validation as in the run) and a row for every DVL epoch (the first W-1 use a window
padded with epoch 0). VRMSE and VMAE are printed per trajectory and overall, scored like the run on epochs k >=
data.eval_from, beside each trajectory's role in the run (train, val, test of its split; other: in none): only a
test trajectory's score is a test score. An error prints one line `error: ...` and exits with status 2.
`inputs` also writes the epochs as the input of the run's MLflow model (dvl_deeponet/mlflow_model.py):
`mlflow models predict -m models:/<model id> -i <inputs> -t json` (or csv; the run prints its model id) gives the
CSV's velocities and covariances.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from .cli.args import parse_args
from .errors import ConfigError, DataError, UserError

if TYPE_CHECKING:  # torch, pandas and the models load inside the functions: --help answers without them
    import pandas as pd

    from .data.akit import Trajectory
    from .inference.loading import TrainedEstimator

TRAJECTORY_FOLDER = re.compile(r"Trajectory(\d+)")
ROLES = ("train", "val", "test")  # the parts of a run's split (conf/split/)
# Under the table: predict scores every trajectory given, the run's own training and validation ones too.
ROLE_NOTE = ("role: the trajectory's part in the run's split {split} (train: trained on, val: the checkpoint chosen "
             "on, test: held out, other: in none);\nscores on train and val trajectories are not test scores")


def trajectory_ids(folder: Path) -> list[int]:
    """The N of every TrajectoryN folder in `folder`, in numeric order."""
    if not folder.is_dir():
        raise DataError(f"input={folder}: no such folder (expected TrajectoryN folders in the A-KIT layout)")
    ids = sorted(int(m.group(1)) for p in folder.iterdir() if p.is_dir() and (m := TRAJECTORY_FOLDER.fullmatch(p.name)))
    if not ids:
        raise DataError(f"input={folder}: holds no TrajectoryN folder (expected the A-KIT layout "
                        "TrajectoryN/{DVL,IMU,GT}_trajectoryN.csv)")
    return ids


def load_trained(args: dict[str, str]) -> TrainedEstimator:
    """The estimator named by run_id= (MLflow; several, comma-separated: their seed ensemble) or ckpt= (a
    Lightning checkpoint, config= optional)."""
    from .inference.loading import TrainedEstimator

    if args.get("run_id"):
        return TrainedEstimator.from_runs(args["run_id"].split(","), args.get("tracking_uri") or None)
    return TrainedEstimator.from_checkpoint(args["ckpt"], args.get("config") or None)


def roles(trained: TrainedEstimator, ids: list[int]) -> dict[int, str]:
    """Each trajectory's part in the run's split (its config's split.train, val, test); other: in none of them."""
    from omegaconf import OmegaConf

    split = {role: list(OmegaConf.select(trained.config, f"split.{role}", default=None) or []) for role in ROLES}
    return {i: next((role for role in ROLES if i in split[role]), "other") for i in ids}


def scores(frame: pd.DataFrame, eval_from: int, role: dict[int, str]) -> pd.DataFrame:
    """VRMSE and VMAE (section 4.2, scoring.metrics) per trajectory and overall, on the epochs the run scores.

    Args:
        frame: `predict`'s frame, each trajectory's rows in epoch order.
        eval_from: the first epoch k of each trajectory that is scored (data.eval_from).
        role: each trajectory's part in the run ({trajectory: train|val|test|other}).

    Returns:
        Per trajectory (T<i>) and overall (all): role (the overall row's: mixed where they differ), epochs, vrmse,
        vmae."""
    import pandas as pd

    from .scoring.metrics import vmae, vrmse
    from .scoring.predictions import PRED, TRUE

    scored = frame[frame.groupby("trajectory").cumcount() >= eval_from]  # the epochs the run scores
    rows = {}
    for name, part in [*((f"T{i}", p) for i, p in scored.groupby("trajectory")), ("all", scored)]:
        if part.empty:
            continue
        v_hat, v = part[PRED].to_numpy(), part[TRUE].to_numpy()
        parts = {role[i] for i in part["trajectory"].unique()}
        rows[name] = {"role": parts.pop() if len(parts) == 1 else "mixed", "epochs": len(part),
                      "vrmse": vrmse(v_hat, v), "vmae": vmae(v_hat, v)}
    return pd.DataFrame(rows).T


def predict(trained: TrainedEstimator, trajectories: list[Trajectory]) -> pd.DataFrame:
    """One frame for all trajectories: trained.predict_trajectory of each (covariances checked), concatenated."""
    import pandas as pd

    return pd.concat([trained.predict_trajectory(traj) for traj in trajectories], ignore_index=True)


def model_inputs(trained: TrainedEstimator, trajectories: list[Trajectory], path: Path) -> pd.DataFrame:
    """The trajectories' epochs as the MLflow model's input table, checked against the format of `path`."""
    import pandas as pd

    from .mlflow_model import check_model_input_path  # imports MLflow: only when asked for

    frame = pd.concat([trained.model_input(traj) for traj in trajectories], ignore_index=True)
    check_model_input_path(frame, path)
    return frame


def write_inputs(frame: pd.DataFrame, path: Path) -> None:
    """The model input table as MLflow's serving JSON (.json) or CSV."""
    from .mlflow_model import write_model_input

    try:
        write_model_input(frame, path)
    except OSError as err:
        raise ConfigError(f"inputs={path}: cannot write it ({err.strerror or err})") from None


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit status (0, or 2 after one `error: ...` line)."""
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv, required=("input", "output"),
                          one_of=("run_id", "ckpt"), optional=("config", "tracking_uri", "cache_dir", "inputs"),
                          usage=__doc__)
        if args is None:
            return 0
        import torch
        from omegaconf import OmegaConf

        from .data.akit import load_trajectory
        from .tracking.store import configure_mlflow

        configure_mlflow()

        torch.set_num_threads(1)  # one epoch per second of data: nothing to gain from more threads
        input_dir, output = Path(args["input"]), Path(args["output"])
        ids = trajectory_ids(input_dir)  # before loading the model: a typo in input= fails fast
        trained = load_trained(args)
        trajectories = [load_trajectory(input_dir, i, args.get("cache_dir") or None) for i in ids]
        frame = predict(trained, trajectories)
        inputs = Path(args["inputs"]) if args.get("inputs") else None
        model_input = model_inputs(trained, trajectories, inputs) if inputs else None  # refused before writing
        try:
            output.parent.mkdir(parents=True, exist_ok=True)
            frame.to_csv(output, index=False)
        except OSError as err:
            raise ConfigError(f"output={output}: cannot write it ({err.strerror or err})") from None
        if inputs:
            write_inputs(model_input, inputs)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    table = scores(frame, trained.eval_from, roles(trained, ids))
    print(f"{trained.name}: {len(frame)} epochs of {len(ids)} trajectories -> {output}")
    print(f"VRMSE / VMAE (m/s) against the DVL velocity on epochs k >= {trained.eval_from} (data.eval_from):")
    print(table.to_string(formatters={"epochs": "{:.0f}".format, "vrmse": "{:.4f}".format,
                                      "vmae": "{:.4f}".format}))
    print(ROLE_NOTE.format(split=OmegaConf.select(trained.config, "split.name", default="?")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
