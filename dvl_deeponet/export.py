"""Export a trained estimator for the vehicle: TorchScript and ONNX with the run's normalization baked in.

    python -m dvl_deeponet.export run_id=<id> [out=exported/<id>] [tracking_uri=...] [formats=torchscript,onnx]

writes `model.pt` (torch.jit.trace), `model.onnx` (torch.onnx.export) and `signature.json` (inputs,
shapes, dtypes, units, run) into `out`, checks that the model files agree with the in-framework estimator
(velocity and covariance), and logs the folder as the run's MLflow artifacts `exported/`. The exported model
takes one epoch's raw window (the `StreamingEstimator.push` output), batch size 1:

    beams   (1, W, 4)   float32  measured beams, m/s (any value where mask = 0)
    mask    (1, W, 4)   float32  beam availability, 1 = measured
    imu     (1, W, 6)   float32  IMU mean per epoch over (t_{k-1}, t_k]: acc xyz m/s^2, gyro xyz rad/s
    t       (1, 1)      float64  time since the trajectory's first epoch, s (as in training; push subtracts it)
    imu_raw (1, 100, 6) float32  the last 100 raw IMU samples (read by BeamsNetV1 only)
    -> v    (1, 3)      float32  body-frame velocity, m/s
    -> covariance (1, 3, 3) float32  its covariance, (m/s)^2: a second output where the estimator reports one
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from .errors import UserError
from .inference.export import FORMATS, check_formats, export
from .inference.loading import TrainedEstimator


def main(argv: list[str] | None = None) -> int:
    """CLI: export a run's estimator (inference.export) and log the files as the run's artifacts `exported/`.

    Args:
        argv: the key=value arguments of the usage above (None: sys.argv[1:]).

    Returns:
        The exit status: 0, or 2 after one `error: ...` line."""
    from .cli.args import parse_args

    try:
        args = parse_args(sys.argv[1:] if argv is None else argv, required=("run_id",),
                          optional=("out", "tracking_uri", "formats"), usage=__doc__)
        if args is None:
            return 0
        formats = (args.get("formats") or ",".join(FORMATS)).split(",")
        check_formats(formats)  # before the run is loaded
        import mlflow
        from mlflow.tracking import MlflowClient

        from .tracking.store import configure_mlflow

        configure_mlflow()
        torch.set_num_threads(1)
        uri = args.get("tracking_uri") or mlflow.get_tracking_uri()
        trained = TrainedEstimator.from_run(args["run_id"], uri)
        out = Path(args.get("out") or Path("exported") / args["run_id"])
        paths = export(trained, out, formats=formats)
        client = MlflowClient(uri)
        for path in paths.values():  # this export's files, never anything else in the folder
            client.log_artifact(args["run_id"], str(path), artifact_path="exported")
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for kind, path in paths.items():
        print(f"{kind:12s} {path}")
    print(f"logged to run {args['run_id']} as artifacts exported/ in {uri}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
