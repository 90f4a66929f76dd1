"""A trained estimator for the vehicle: TorchScript and ONNX with the run's normalization baked in.

`export(trained, folder)` writes `model.pt` (torch.jit.trace), `model.onnx` (torch.onnx.export) and `signature.json`
(inputs, shapes, dtypes, units, run) into `folder`, each model file checked against the in-framework estimator
(the round trips: written, read back, run on one example). The exported model takes one epoch's raw window (the
`StreamingEstimator.push` output), batch size 1:

    beams   (1, W, 4)   float32  measured beams, m/s (any value where mask = 0)
    mask    (1, W, 4)   float32  beam availability, 1 = measured
    imu     (1, W, 6)   float32  IMU mean per epoch over (t_{k-1}, t_k]: acc xyz m/s^2, gyro xyz rad/s
    t       (1, 1)      float64  time since the trajectory's first epoch, s (as in training; push subtracts it)
    imu_raw (1, 100, 6) float32  the last 100 raw IMU samples (read by BeamsNetV1 only)
    -> v    (1, 3)      float32  body-frame velocity, m/s
    -> covariance (1, 3, 3) float32  its covariance, (m/s)^2, recalibrated on validation (Estimator.estimate); a
                                     second output only where the estimator reports one (reports_covariance)

The command `python -m dvl_deeponet.export` (dvl_deeponet/export.py) exports a run and logs the files to it.
"""

from __future__ import annotations

import json
import logging
import re
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..cli.extras import require
from ..config.files import writable_folder
from ..data.batch import BEAM_CHANNELS, measured
from ..data.envelope import TOLERANCE
from ..data.layout import IMU_RAW_SAMPLES
from ..errors import ConfigError
from .guards import check_recorded_imu
from .loading import TrainedEstimator
from .trajectories import reads_time

INPUTS = ("beams", "mask", "imu", "t", "imu_raw")
OUTPUTS = ("v", "covariance")  # the second only where the estimator reports a covariance
FORMATS = ("torchscript", "onnx")
CHECK_TOLERANCE = 1e-4  # a traced graph that drifts further from eager mode is a broken export, not rounding
ONNX_OPSET = 18


class ExportError(ConfigError):
    """The estimator cannot be exported to a format (the message names the model, the format and why)."""


class ExportedEstimator(nn.Module):
    """Raw sensor window -> v_hat (1, 3) and, where the estimator reports one, its covariance (1, 3, 3): masking
    y^p = M y (eq. 7), the run's normalization, the estimator (Estimator.estimate)."""

    def __init__(self, trained: TrainedEstimator):
        """Wrap trained.estimator with the run's batch builder (its normalizer as buffers, saved in the file).

        Args:
            trained: the loaded run."""
        super().__init__()
        self.estimator = trained.estimator
        self.builder = trained.builder  # the run's batch builder (data.batch), the data module's
        self.reports_covariance = trained.estimator.reports_covariance  # fixed when traced: one graph, one outputs

    @property
    def outputs(self) -> tuple[str, ...]:
        """The names of the exported model's outputs: v, and covariance where the estimator reports one."""
        return OUTPUTS if self.reports_covariance else OUTPUTS[:1]

    def forward(self, beams, mask, imu, t, imu_raw):
        """The estimator on the batch contract built from one raw window.

        Args:
            beams, mask, imu, t, imu_raw: the window, as INPUTS (the module docstring) lays them out.

        Returns:
            v_hat (1, 3), m/s; with a covariance the pair (v_hat, P (1, 3, 3) (m/s)^2)."""
        batch = self.builder(measured(beams, mask), mask, imu, t, imu_raw)
        if not self.reports_covariance:
            return self.estimator(batch)
        v, P = self.estimator.estimate(batch)
        return v, P.to(v.dtype)  # float32 as v: what the signature declares


def example_inputs(trained: TrainedEstimator) -> dict[str, np.ndarray]:
    """A plausible epoch for tracing and the self-check: the training means (a cruising vehicle), all beams.

    Args:
        trained: the loaded run (its normalizer and input settings).

    Returns:
        The raw window of INPUTS, batch size 1."""
    norm, settings = trained.normalizer, trained.settings
    w, mean = settings.window, np.asarray(norm.branch_mean)
    beams = mean[:BEAM_CHANNELS] if np.abs(mean[:BEAM_CHANNELS]).sum() > 0 else settings.H @ np.array([1.0, 0.0, 0.1])
    imu = mean[BEAM_CHANNELS:] if settings.use_imu else np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0])
    ramp = np.linspace(0.98, 1.0, w)[:, None]  # epochs that differ a little, so the window matters
    return {
        "beams": (ramp * beams)[None].astype(np.float32),
        "mask": np.ones((1, w, 4), np.float32),
        "imu": np.repeat(imu[None, None], w, axis=1).astype(np.float32),
        "t": np.array([[norm.tau_mean + norm.tau_std]], np.float64),
        "imu_raw": np.repeat(imu[None, None], IMU_RAW_SAMPLES, axis=1).astype(np.float32),
    }


def as_tensors(inputs: dict[str, np.ndarray]) -> tuple[torch.Tensor, ...]:
    """The exported model's positional inputs.

    Args:
        inputs: the raw window by name (`StreamingEstimator.push`, `example_inputs`).

    Returns:
        Its arrays as tensors, in INPUTS order."""
    return tuple(torch.from_numpy(np.ascontiguousarray(inputs[name])) for name in INPUTS)


def short(err: BaseException) -> str:
    """Why an exporter failed, in one line: its deepest cause (its full report is pages long).

    Args:
        err: what the exporter raised.

    Returns:
        The line."""
    while err.__cause__ is not None or err.__context__ is not None:
        err = err.__cause__ or err.__context__
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(err))
    if op := re.search(r"No ONNX function found for <OpOverload\(op='([^']+)'", text):
        return f"it uses {op.group(1)}, which has no ONNX operator"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return f"{type(err).__name__}: {lines[0] if lines else ''}"


def export_torchscript(wrapper: ExportedEstimator, example: tuple[torch.Tensor, ...], path: Path) -> None:
    """torch.jit.trace of the wrapper (fixed shapes, batch 1), saved with torch.jit.save.

    Args:
        wrapper: the model to trace.
        example: its positional inputs (`as_tensors`).
        path: the file to write.

    Returns:
        None; an ExportError saying why it cannot be traced."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # TracerWarnings on constant shapes: batch 1 and W are fixed by design
            traced = torch.jit.trace(wrapper, example, check_trace=True)
    except Exception as err:
        raise ExportError(f"cannot be traced to TorchScript: {short(err)}") from err
    traced.save(str(path))


def export_onnx(wrapper: ExportedEstimator, example: tuple[torch.Tensor, ...], path: Path) -> None:
    """torch.onnx.export (the torch.export-based exporter; needs onnxscript), one self-contained file.

    Args:
        wrapper: the model to export.
        example: its positional inputs (`as_tensors`).
        path: the file to write.

    Returns:
        None; an ExportError saying why it cannot be exported."""
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # e.g. "torchvision is not installed": noise for a model that uses none of it
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(wrapper, example, str(path), input_names=list(INPUTS), output_names=list(wrapper.outputs),
                              opset_version=ONNX_OPSET, dynamo=True, external_data=False, verbose=False)
    except ImportError as err:
        raise ExportError(f"the onnx export needs the packages onnx and onnxscript ({err})") from err
    except Exception as err:
        raise ExportError(f"cannot be exported to onnx: {short(err)}") from err
    finally:
        quiet.setLevel(level)


def onnx_session(path: str | Path):
    """An ONNX Runtime session on one CPU thread (the vehicle budget this project targets).

    Args:
        path: an exported model.onnx.

    Returns:
        The onnxruntime.InferenceSession."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def run_onnx(session, inputs: dict[str, np.ndarray]) -> np.ndarray:
    """The exported model's velocity (`onnx_outputs`' v).

    Args:
        session: an `onnx_session`.
        inputs: the raw window by name (`StreamingEstimator.push`).

    Returns:
        v (1, 3), float32."""
    return onnx_outputs(session, inputs)["v"]


def onnx_outputs(session, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every output of the exported model; only the inputs the graph kept are fed (unused ones may be pruned).

    Args:
        session: an `onnx_session`.
        inputs: the raw window by name (`StreamingEstimator.push`).

    Returns:
        {"v": (1, 3)} and, where the estimator reports one, {"covariance": (1, 3, 3)}, float32."""
    names = {i.name for i in session.get_inputs()}
    outputs = [o.name for o in session.get_outputs()]
    return dict(zip(outputs, session.run(outputs, {k: v for k, v in inputs.items() if k in names}), strict=True))


def export(trained: TrainedEstimator, folder: str | Path, formats=FORMATS) -> dict[str, Path]:
    """Write TorchScript and/or ONNX of `trained` and signature.json into folder; each is checked against eager.

    Args:
        trained: the loaded run.
        folder: new, empty or an earlier export's (`check_own_folder`).
        formats: some of FORMATS.

    Returns:
        {format or "signature": the file written}; an ExportError (and no file left) where a format fails."""
    check_recorded_imu(trained.settings.attitude, "export")
    check_formats(formats)
    folder = Path(folder)
    check_own_folder(folder)
    writable_folder(folder, f"out={folder}", create=True)
    wrapper = ExportedEstimator(trained).eval()
    inputs = example_inputs(trained)
    example = as_tensors(inputs)
    with torch.inference_mode():
        expected = named_outputs(wrapper, wrapper(*example))
    paths: dict[str, Path] = {}
    for fmt in FORMATS:
        if fmt not in formats:
            continue
        paths[fmt] = folder / FILES[fmt]
        try:
            got = EXPORTERS[fmt](wrapper, example, inputs, paths[fmt])
            check(fmt, got, expected)
        except ExportError as err:
            for path in paths.values():  # no half export: a folder holds a checked set of files or none
                path.unlink(missing_ok=True)
            other = "formats=torchscript, or " if fmt == "onnx" else ""
            raise ExportError(f"model={trained.model}: {err}; use {other}the in-framework "
                              "TrainedEstimator.stream()") from None
    paths["signature"] = folder / SIGNATURE
    paths["signature"].write_text(json.dumps(signature(trained), indent=2) + "\n")
    return paths


def check_formats(formats) -> None:
    """Stop unless every format is one of FORMATS and its packages are installed (onnx: the extra 'export').

    Args:
        formats: the formats asked for.

    Returns:
        None; a ConfigError naming the option."""
    unknown = set(formats) - set(FORMATS)
    if unknown:
        raise ConfigError(f"formats={sorted(unknown)}: expected some of {', '.join(FORMATS)}")
    if "onnx" in formats:
        require("export", f"formats={','.join(formats)}", "formats=torchscript exports without it")


def check_own_folder(folder: Path) -> None:
    """Stop unless `out` is new, empty or an earlier export's: what the command uploads to the run is its own
    files alone, and files of the user's beside them would be taken for part of the export.

    Args:
        folder: the export's folder.

    Returns:
        None; a ConfigError naming what else it holds."""
    own = {*FILES.values(), SIGNATURE}
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"out={folder}: not a folder (expected a new or empty folder for the exported files)")
    if folder.is_dir() and (other := sorted(p.name for p in folder.iterdir() if p.name not in own or not p.is_file())):
        raise ConfigError(f"out={folder}: holds {', '.join(other[:3])}{' ...' if len(other) > 3 else ''}, which "
                          "export does not write (expected a new or empty folder, or an earlier export's)")


def named_outputs(wrapper: ExportedEstimator, outputs) -> dict[str, np.ndarray]:
    """A model's outputs (v, or the pair v and covariance) by name (`ExportedEstimator.outputs`)."""
    outputs = outputs if isinstance(outputs, tuple | list) else (outputs,)
    return {name: out.numpy() for name, out in zip(wrapper.outputs, outputs, strict=True)}


def torchscript_roundtrip(wrapper, example, inputs, path: Path) -> dict[str, np.ndarray]:
    """Export to TorchScript, reload the file and run it on the example.

    Args:
        wrapper, example, inputs, path: the model, its positional and named inputs, the file to write.

    Returns:
        The reloaded model's outputs by name: v (1, 3) and, with a covariance, covariance (1, 3, 3)."""
    export_torchscript(wrapper, example, path)
    with torch.inference_mode():
        return named_outputs(wrapper, torch.jit.load(str(path))(*example))


def onnx_roundtrip(wrapper, example, inputs, path: Path) -> dict[str, np.ndarray]:
    """Export to ONNX, open the file in ONNX Runtime and run it on the example.

    Args:
        wrapper, example, inputs, path: the model, its positional and named inputs, the file to write.

    Returns:
        ONNX Runtime's outputs by name: v (1, 3) and, with a covariance, covariance (1, 3, 3)."""
    export_onnx(wrapper, example, path)
    return onnx_outputs(onnx_session(path), inputs)


FILES = {"torchscript": "model.pt", "onnx": "model.onnx"}
SIGNATURE = "signature.json"
EXPORTERS = {"torchscript": torchscript_roundtrip, "onnx": onnx_roundtrip}


def check(fmt: str, got: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> None:
    """Stop when an exported graph does not compute what eager mode computes (e.g. traced-away control flow), for
    the velocity and, where there is one, the covariance.

    Args:
        fmt: the format, for the message.
        got: the exported model's outputs on the example, by name.
        expected: eager mode's.

    Returns:
        None; an ExportError naming the output beyond CHECK_TOLERANCE (or one missing)."""
    if set(got) != set(expected):
        raise ExportError(f"the {fmt} export has the outputs {', '.join(got)}, eager mode {', '.join(expected)}")
    for name, want in expected.items():
        have = got[name]
        if have.shape != want.shape or not np.allclose(have, want, rtol=0, atol=CHECK_TOLERANCE):
            raise ExportError(f"the {fmt} export gives {name} = {have.ravel().tolist()}, eager mode "
                              f"{want.ravel().tolist()}: the model does not trace faithfully")


def signature(trained: TrainedEstimator) -> dict:
    """What a vehicle integrator needs beside the model file (signature.json).

    Args:
        trained: the loaded run.

    Returns:
        Its inputs, output, units, beam geometry, plausible ranges, padding, training inputs and provenance."""
    settings = trained.settings
    w = settings.window
    return {
        "run_id": trained.run_id,
        "run_name": trained.name,
        "model": trained.model,
        "variant": trained.variant,
        "window": w,
        "inputs": {
            "beams": {"shape": [1, w, 4], "dtype": "float32", "unit": "m/s", "note": "oldest epoch first"},
            "mask": {"shape": [1, w, 4], "dtype": "float32", "note": "1 = beam measured, 0 = missing"},
            "imu": {"shape": [1, w, 6], "dtype": "float32", "unit": "m/s^2 (acc xyz), rad/s (gyro xyz)",
                    "note": "mean of the IMU samples in (t_{k-1}, t_k]"},
            "t": {"shape": [1, 1], "dtype": "float64", "unit": "s",
                  "note": "time since the trajectory's first epoch (subtract it from the vehicle's clock)"},
            "imu_raw": {"shape": [1, IMU_RAW_SAMPLES, 6], "dtype": "float32",
                        "note": "last 100 raw IMU samples (read by BeamsNetV1 only)"},
        },
        "output": {"v": {"shape": [1, 3], "dtype": "float32", "unit": "m/s", "frame": "body"}} | ({
            "covariance": {"shape": [1, 3, 3], "dtype": "float32", "unit": "(m/s)^2", "frame": "body",
                           "note": "the velocity's covariance, recalibrated on validation (the second output)"}}
            if trained.estimator.reports_covariance else {}),
        "beam_angle_deg": settings.beam_angle_deg,
        "azimuths_deg": list(settings.azimuths_deg),
        # the model does not check its inputs: the vehicle refuses values beyond these, as StreamingEstimator does
        "plausible_ranges": {group: {"max_abs": limit, "unit": unit}
                             for group, (limit, unit) in settings.ranges.items()},
        "padding": "until W epochs are seen, repeat the first epoch; until 100 IMU samples, the first sample",
        # what training saw: outside it (within the relative tolerance) StreamingEstimator answers by its fallback
        "training_inputs": None if trained.envelope is None else trained.envelope.state() | {
            "tolerance": TOLERANCE, "reads_time": reads_time(trained),
            "note": "patterns: bit i set where beam i+1 was measured; partial_run: the longest run of epochs with a "
                    "beam missing; a gap beyond spacing_s starts the window again"},
        "torch": torch.__version__,
    }
