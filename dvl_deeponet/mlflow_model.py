"""A run's estimator as an MLflow model (pyfunc): a table of DVL epochs in, body-frame velocities out.

Every run logs it (`log_estimator_model` of the objects the run built, `run_model`, at the run's end by its
record; an MLflow 3 LoggedModel of the run, named after the run, at its kept epoch), with its resolved config.yaml
and kept checkpoint (weights, fitted state, normalization; none where it has neither) as artifacts. It is
`models:/<model id>` (the run's summary prints it) or `runs:/<id>/<its name>`; our loaders take `runs:/<id>/model`. So

    python -m dvl_deeponet.predict run_id=<id> input=<folder> output=pred.csv inputs=input.json
    mlflow models predict -m models:/<model id> -i input.json -t json -o out.json --env-manager local
    mlflow.pyfunc.load_model("models:/<model id>").predict(trained.model_input(traj))

give the same velocities. The input has one row per DVL epoch (`TrainedEstimator.model_input`):

    trajectory        long    rows are grouped by it, ordered by t, and windowed as predict does
    t                 double  s
    beam1 .. beam4    double  measured beams, m/s; NaN (JSON NaN, empty CSV cell) = missing beam
    acc_x .. gyro_z   double  IMU mean over (t_{k-1}, t_k]: m/s^2, rad/s (optional for variant II)
    imu_raw           array   only for estimators that read it (BeamsNetV1): per epoch the last 100
                              raw IMU samples, 100 x 6 (acc xyz, gyro xyz); JSON input only, and
                              MLflow's check of the nested arrays costs about 1 s per 400 epochs

and the output one row per input row, in its order: trajectory, t, v_pred_x, v_pred_y, v_pred_z (m/s), and
where the estimator reports a covariance its six entries cov_xx, cov_xy, cov_xz, cov_yy, cov_yz, cov_zz ((m/s)^2).
The first W-1 epochs of a trajectory get windows padded with its first epoch, as in predict, so only a table
holding whole trajectories (from their first epoch) reproduces predict row for row.

The model's code is three lines naming `dvl_deeponet.mlflow_model.VelocityModel` (MLflow's "models from
code", no pickle): it is served by an environment with this package installed (`--env-manager local`
in the project's virtualenv). MLflow's own loaders (`mlflow.pyfunc.load_model`, `mlflow models predict`) execute
the code file the store holds under the model, whatever it now says: they are for stores you trust. `load_model`
below executes nothing of the store: it downloads the model into a fresh folder, requires exactly the files and
MLmodel keys of a logged model (`check_model_files`), and builds the estimator with the installed package from the
config (read as data, its targets allow-listed) and the checkpoint (tensors only). Its requirements.txt pins
dvl-deeponet, which is not on PyPI, so the virtualenv/uv/conda managers need the package's wheel on their index.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import NamedTuple

import mlflow
import pandas as pd
from mlflow.models import ModelSignature
from mlflow.types import ColSpec, DataType, Schema
from mlflow.types.schema import Array
from omegaconf import DictConfig, OmegaConf
from packaging.version import Version

from .data.akit import Trajectory
from .data.batch import branch_dim
from .errors import ConfigError
from .inference.loading import IMU_COLUMNS, RAW_IMU_COLUMN, TrainedEstimator, identity_normalizer, resolved
from .models.base import Estimator
from .scoring.predictions import BEAMS, COV, PRED
from .tracking.store import configure_mlflow
from .tracking.ui import NOTE_TAG
from .tracking.versions import EARLIER_MODEL_FILES, EARLIER_MODEL_HINT

MODEL_NAME = "model"  # runs:/<id>/model
# The model's code (MLflow "models from code", no pickle): it names the class of the installed package.
MODEL_CODE = """import mlflow
from dvl_deeponet.mlflow_model import VelocityModel

mlflow.models.set_model(VelocityModel())
"""
EXAMPLE_EPOCHS = 5  # rows of the logged input example: enough to show the layout, cheap to validate
# What loading and predicting imports (inference -> models, data.inputs, Hydra; no Lightning): listed, because
# MLflow's inference of requirements loads the model in a subprocess and costs seconds.
REQUIREMENTS = ("dvl-deeponet", "mlflow", "torch", "hydra-core", "omegaconf", "numpy", "pandas", "platformdirs")


class VelocityModel(mlflow.pyfunc.PythonModel):
    """pyfunc wrapper of `TrainedEstimator.predict_table`, rebuilt from the model's config and checkpoint."""

    def load_context(self, context) -> None:
        """Rebuild the estimator from the artifacts config (resolved config.yaml) and checkpoint (if learnable)."""
        configure_mlflow()
        self.trained = TrainedEstimator.from_config(context.artifacts["config"], context.artifacts.get("checkpoint"),
                                                    stored=True)

    def predict(self, context, model_input: pd.DataFrame, params=None) -> pd.DataFrame:
        """Velocities (and covariances: ModelInputTable.predict_table) of the DVL epochs of `model_input`, in order."""
        return self.trained.predict_table(pd.DataFrame(model_input))


def signature(trained: TrainedEstimator, raw_imu: bool) -> ModelSignature:
    """The input and output schema of `trained`'s model (IMU means optional without the IMU; COV with a covariance)."""
    inputs = [ColSpec(DataType.long, "trajectory"), ColSpec(DataType.double, "t"),
              *(ColSpec(DataType.double, b) for b in BEAMS),
              *(ColSpec(DataType.double, c, required=trained.use_imu) for c in IMU_COLUMNS)]
    if raw_imu:
        inputs.append(ColSpec(Array(Array(DataType.double)), RAW_IMU_COLUMN))
    outputs = [ColSpec(DataType.long, "trajectory"), ColSpec(DataType.double, "t"),
               *(ColSpec(DataType.double, c) for c in (*PRED, *(COV if trained.reports_covariance else ())))]
    return ModelSignature(inputs=Schema(inputs), outputs=Schema(outputs))


def pip_requirements() -> list[str]:
    """REQUIREMENTS pinned to the installed versions, without local labels (torch 2.13.0+cpu: torch==2.13.0)."""
    pinned = []
    for name in REQUIREMENTS:
        try:
            pinned.append(f"{name}=={Version(version(name)).public}")
        except PackageNotFoundError:  # e.g. dvl_deeponet run from a source tree that is not installed
            pass
    return pinned


def log_estimator_model(cfg: DictConfig, trained: TrainedEstimator, checkpoint: str | None,
                        example_trajectory: Trajectory, step: int = 0, name: str = MODEL_NAME,
                        description: str | None = None) -> str | None:
    """Log a run's estimator as the MLflow model `name` of the active run (a LoggedModel of MLflow 3).

    Args:
        cfg: the run's config, written as the model's config.yaml (resolved): what the model is rebuilt from.
        trained: the estimator as the model serves it (run_model: the run's objects; or TrainedEstimator.from_config
            of `cfg` and `checkpoint`), read for the signature and the input example only.
        checkpoint: the kept checkpoint, the model's weights and input statistics (None: a model-based estimator
            without fitted state).
        example_trajectory: its first epochs are the input example (the run passes its first test trajectory).
        step: the step MLflow links the run's metrics of to the model; the run passes its kept epoch, and then logs
            the kept estimator's scores with the model id and their datasets (tracking.RunLogger.log_kept).
        name: the model's name (the run passes its own, tracking.ui.model_name).
        description: what the UI shows as the model's description (None: none).

    Returns:
        the model id; None when it is not logged (tag `mlflow_model` says why).
    """
    if cfg.data.clock != "local":  # the trunk read a clock only A-KIT's thirteen files define
        mlflow.set_tag("mlflow_model", f"not logged: data.clock={cfg.data.clock} places each trajectory on one clock "
                       "through A-KIT's trajectories, which a new trajectory is not on")
        return None
    if trained.attitude.source != "none":  # its input table carries the IMU as recorded, not the attitude
        mlflow.set_tag("mlflow_model", f"not logged: data.attitude.source={trained.attitude.source} needs the "
                       "attitude as a model input; predict from the run on trajectory files")
        return None
    example = trained.model_input(example_trajectory).iloc[:EXAMPLE_EPOCHS]
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "config.yaml"
        config.write_text(OmegaConf.to_yaml(cfg, resolve=True))  # the input; what was tuned is in the checkpoint
        code = Path(tmp) / "velocity_model.py"
        code.write_text(MODEL_CODE)
        artifacts = {"config": str(config)} | ({"checkpoint": str(checkpoint)} if checkpoint else {})
        with no_bytecode():  # MLflow imports the saved code file to check the example: no __pycache__ beside it
            return mlflow.pyfunc.log_model(name=name, python_model=str(code), artifacts=artifacts,
                                           signature=signature(trained, RAW_IMU_COLUMN in example), step=step,
                                           input_example=example, pip_requirements=pip_requirements(),
                                           tags={NOTE_TAG: description} if description else None).model_id


@contextmanager
def no_bytecode() -> Iterator[None]:
    """Write no .pyc inside: a logged model holds exactly its files (check_model_files), no unchecked __pycache__."""
    before, sys.dont_write_bytecode = sys.dont_write_bytecode, True
    try:
        yield
    finally:
        sys.dont_write_bytecode = before


class RunModel(NamedTuple):
    """A run's model as the run's record logs it (tracking.RunRecord.log_result): what log_estimator_model takes.

    Args:
        config: the run's config.
        trained: its estimator as the model serves it (run_model).
        checkpoint: the kept checkpoint (None: nothing kept).
        example: the trajectory whose first epochs are the input example.
    """

    config: DictConfig
    trained: TrainedEstimator
    checkpoint: str | None
    example: Trajectory

    def log(self, step: int, name: str, description: str) -> str | None:
        """log_estimator_model at `step`, named `name`, with `description`; the model id (None: not logged)."""
        return log_estimator_model(self.config, self.trained, self.checkpoint, self.example, step, name, description)


def run_model(cfg: DictConfig, estimator: Estimator, datamodule, checkpoint: str | None) -> RunModel:
    """The model of a tested run, from the objects it built rather than from its files: its estimator (the kept
    weights loaded, as the test left it) and its data module's input statistics, which are what the kept checkpoint
    holds (data.inputs.checkpoint_inputs). Served as `load_model` serves the logged files: a run that keeps no
    checkpoint has identity statistics and no training envelope.

    Args:
        cfg: the run's config.
        estimator: the run's estimator with the kept weights (put in eval mode).
        datamodule: the run's data module (set up): its normalizer, IMU alignment, envelope and trajectories.
        checkpoint: the kept checkpoint (None: nothing kept).

    Returns:
        the RunModel, its input example the first test trajectory's first epochs.
    """
    if checkpoint:  # the envelope of what training saw, as inference.loading loads it
        normalizer, alignment, envelope = (datamodule.normalizer, datamodule.attitude.alignment,
                                           datamodule.envelope if estimator.learnable else None)
    else:  # as inference.loading.load_estimator builds a model-based estimator without a checkpoint
        normalizer, alignment, envelope = identity_normalizer(branch_dim(cfg.variant.use_imu)), None, None
    trained = TrainedEstimator(estimator, normalizer, resolved(cfg), alignment=alignment, envelope=envelope)
    return RunModel(cfg, trained, checkpoint, datamodule.trajectories[cfg.split.test[0]])


def check_model_input_path(frame: pd.DataFrame, path: str | Path) -> None:
    """Refuse, before anything is written, a CSV path for a table that has no CSV form."""
    if Path(path).suffix != ".json" and RAW_IMU_COLUMN in frame:
        raise ConfigError(f"{path}: the column {RAW_IMU_COLUMN} (100 x 6 per epoch) has no CSV form: "
                          "write .json")


def write_model_input(frame: pd.DataFrame, path: str | Path) -> None:
    """Write a model-input table for `mlflow models predict`: .json as MLflow's serving input, else CSV."""
    check_model_input_path(frame, path)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".json":
        from mlflow.models import convert_input_example_to_serving_input

        path.write_text(convert_input_example_to_serving_input(frame))
    else:
        frame.to_csv(path, index=False)


# The files a logged model holds (MLflow 3.1 to 3.18 write these for a models-from-code pyfunc), and its MLmodel's
# keys. Loading reads only MLmodel, the code file (compared with MODEL_CODE), the config and the checkpoint; any
# other file or key could be something MLflow acts on (`data`, `code`, a pickled `python_model`, `__pycache__/`).
MODEL_LOADER = "mlflow.pyfunc.loaders.code_model"
CODE_FILE = "velocity_model.py"
CONFIG_FILE = "artifacts/config.yaml"
MODEL_FILES = {"MLmodel", CODE_FILE, CONFIG_FILE}
OPTIONAL_FILES = {"conda.yaml", "python_env.yaml", "requirements.txt", "input_example.json",
                  "serving_input_example.json", "registered_model_meta"}
MLMODEL_KEYS = {"artifact_path", "flavors", "is_signature_from_type_hint", "mlflow_version", "model_id",
                "model_size_bytes", "model_uuid", "prompts", "run_id", "saved_input_example_info", "signature",
                "type_hint_from_example", "utc_time_created", "metadata"}
PYFUNC_KEYS = {"artifacts", "cloudpickle_version", "code", "env", "loader_module", "model_code_path",
               "python_version", "streamable"}
ENV_FILES = {"conda": "conda.yaml", "virtualenv": "python_env.yaml"}


def model_files(folder: Path, shown: str) -> set[str]:
    """The folder's files (relative, '/'-separated); a ConfigError for anything that is not a plain file or folder
    (a link, a FIFO, a device): every byte loading reads is in the folder itself."""
    found = set()
    for path in sorted(folder.rglob("*")):
        name = path.relative_to(folder).as_posix()
        if path.is_symlink() or not (path.is_file() or path.is_dir()):
            raise ConfigError(f"{shown}: {name} is not a plain file or folder; refusing to load it")
        if path.is_file():
            found.add(name)
    return found


def mapping(node, key: str, shown: str) -> dict:
    """node[key] where it must be a mapping (MLmodel's flavors, artifacts, ...); else the model is not ours."""
    value = node.get(key) if isinstance(node, dict) else None
    if not isinstance(value, dict):
        raise ConfigError(f"{shown}: not an MLflow model of dvl_deeponet (its MLmodel has no mapping {key})")
    return value


def check_model_files(folder: Path, shown: str) -> dict:
    """The MLmodel of a model folder whose files are exactly a logged model of this package's: MLflow's
    models-from-code loader, MODEL_CODE as its code file, the config and (for a trained estimator) one checkpoint
    as artifacts, and no other file or MLmodel key; else one ConfigError naming what is not."""
    import yaml

    try:
        meta = yaml.safe_load((folder / "MLmodel").read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise ConfigError(f"{shown}: not an MLflow model of dvl_deeponet (MLmodel: {type(err).__name__})") from None
    flavors = mapping(meta, "flavors", shown)
    pyfunc = mapping(flavors, "python_function", shown)
    artifacts = mapping(pyfunc, "artifacts", shown)
    paths = {name: mapping(artifacts, name, shown).get("path") for name in artifacts}
    checkpoint = paths.get("checkpoint")
    expected = MODEL_FILES | ({checkpoint} if isinstance(checkpoint, str) else set())
    files = model_files(folder, shown)
    problems = [
        *([f"other keys {sorted(map(str, set(meta) - MLMODEL_KEYS))}"] if set(meta) - MLMODEL_KEYS else []),
        *([f"flavors {sorted(map(str, flavors))}"] if set(flavors) != {"python_function"} else []),
        *([f"python_function keys {sorted(map(str, set(pyfunc) - PYFUNC_KEYS))}"] if set(pyfunc) - PYFUNC_KEYS else []),
        *([f"loader_module {pyfunc.get('loader_module')}"] if pyfunc.get("loader_module") != MODEL_LOADER else []),
        *([f"code paths {pyfunc['code']}"] if pyfunc.get("code") else []),
        *([f"model_code_path {pyfunc.get('model_code_path')}"]
          if Path(str(pyfunc.get("model_code_path"))).name != CODE_FILE else []),
        *([f"env {pyfunc.get('env')}"] if pyfunc.get("env", ENV_FILES) != ENV_FILES else []),
        *([f"artifacts {sorted(map(str, artifacts))}"] if not {"config"} <= set(artifacts) <= {"config", "checkpoint"}
          else []),
        *([f"the config at {paths.get('config')}"] if paths.get("config") != CONFIG_FILE else []),
        *([f"the checkpoint at {checkpoint}"] if "checkpoint" in paths and not (
            isinstance(checkpoint, str) and checkpoint.startswith("artifacts/") and checkpoint.count("/") == 1
            and checkpoint.endswith(".ckpt")) else []),
        *([f"missing files {sorted(expected - files)}"] if expected - files else []),
        *([f"other files {sorted(files - expected - OPTIONAL_FILES)}"] if files - expected - OPTIONAL_FILES else []),
    ]
    if not problems and (folder / CODE_FILE).read_bytes() != MODEL_CODE.encode():
        problems.append("a model code file that is not dvl_deeponet's")
    if problems:
        earlier = any(EARLIER_MODEL_FILES.fullmatch(name) for name in files)
        raise ConfigError(f"{shown}: not a logged model of dvl_deeponet as it was logged ({'; '.join(problems)}); "
                          f"refusing to load it{EARLIER_MODEL_HINT if earlier else ''}")
    return meta


def download_model(model_uri: str, tracking_uri: str | None, folder: Path) -> Path:
    """The model `model_uri` (runs:/<run id>/<name>, models:/<model id>, models:/<name>/<version>, or a local folder)
    downloaded into `folder` from the store `tracking_uri` (None: MLflow's), which every lookup uses: MLflow's own
    resolution of runs:/ URIs asks the default store for the run's logged models."""
    from mlflow.exceptions import MlflowException
    from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository
    from mlflow.tracking import MlflowClient

    from .tracking.store import check_existing_store

    if ":/" not in model_uri:
        if not Path(model_uri).is_dir():
            raise ConfigError(f"{model_uri}: no such model folder (expected runs:/<run id>/model, "
                              "models:/<model id> or a downloaded model's folder)")
        return Path(model_uri)
    uri = tracking_uri or mlflow.get_tracking_uri()
    check_existing_store(uri)  # a store that is not there is an error, never a new empty one
    client = MlflowClient(uri)
    scheme, _, rest = model_uri.partition(":/")
    first, _, second = rest.strip("/").partition("/")
    try:
        if scheme == "runs" and first and second and "/" not in second:
            run = client.get_run(first)
            # runs:/<id>/model: the run's model, whatever its name (each run logs one, named after the run)
            by = f"source_run_id = '{first}'" if second == MODEL_NAME else f"name = '{second}'"
            models = client.search_logged_models([run.info.experiment_id], filter_string=by, order_by=[
                {"field_name": "creation_timestamp", "ascending": False}])
            source = next((m.artifact_location for m in models if m.source_run_id == first), None)
            if source is None:
                raise ConfigError(f"{model_uri}: run {first} has no logged model named {second}")
        elif scheme == "models" and first and not second:
            source = client.get_logged_model(first).artifact_location
        elif scheme == "models" and first and second:
            source = client.get_model_version_download_uri(first, second)
        else:
            raise ConfigError(f"{model_uri}: expected runs:/<run id>/model, models:/<model id>, "
                              "models:/<name>/<version> or a downloaded model's folder")
        folder.mkdir(parents=True)
        return Path(get_artifact_repository(source, tracking_uri=uri).download_artifacts("", str(folder)))
    except (MlflowException, OSError) as err:
        raise ConfigError(f"{model_uri}: cannot download it from {uri} ({str(err).splitlines()[0]})") from None


class CheckedModel:
    """The pyfunc implementation of a model whose files were checked: `VelocityModel.predict` on the estimator
    built from its config and checkpoint by the installed package (nothing of the store is executed)."""

    def __init__(self, trained: TrainedEstimator):
        self.model = VelocityModel()
        self.model.trained = trained

    def predict(self, data, params=None) -> pd.DataFrame:
        return self.model.predict(None, data, params)


def load_model(model_uri: str, tracking_uri: str | None = None) -> mlflow.pyfunc.PyFuncModel:
    """A run's MLflow model (e.g. runs:/<id>/model) as a pyfunc model, built without running any of its files.

    The model is downloaded into a fresh folder (from the store `tracking_uri`, None: MLflow's), its files must be
    exactly those of a logged model (check_model_files), its config is read as data and its checkpoint as tensors,
    the estimator is built by the installed package from them (its targets allow-listed), and its signature must be
    the one that estimator has. `mlflow.pyfunc.load_model` instead executes the code file the store holds."""
    from mlflow.models import Model

    configure_mlflow()  # no download bar
    with tempfile.TemporaryDirectory() as tmp:
        folder = download_model(model_uri, tracking_uri, Path(tmp) / "download")
        meta = check_model_files(folder, model_uri)
        built = Path(tmp) / "built"  # what is built from: copies, so nothing changes under the check
        built.mkdir()
        shutil.copyfile(folder / CONFIG_FILE, built / "config.yaml")
        checkpoint = meta["flavors"]["python_function"]["artifacts"].get("checkpoint")
        if checkpoint:
            shutil.copyfile(folder / checkpoint["path"], built / "checkpoint.ckpt")
        trained = TrainedEstimator.from_config(built / "config.yaml", built / "checkpoint.ckpt" if checkpoint else None,
                                               shown=f"{model_uri}/{checkpoint['path']}" if checkpoint else None,
                                               stored=True)
        try:
            model_meta = Model.load(str(folder / "MLmodel"))
        except Exception as err:  # noqa: BLE001  MLflow's own parse of a signature someone edited
            raise ConfigError(f"{model_uri}: its MLmodel cannot be read ({type(err).__name__})") from None
    expected = signature(trained, trained.reads_raw_imu())
    if model_meta.signature is None or model_meta.signature.to_dict() != expected.to_dict():
        raise ConfigError(f"{model_uri}: its signature is not the one its estimator ({trained.model}) has; "
                          "refusing to load it")
    return mlflow.pyfunc.PyFuncModel(model_meta=model_meta, model_impl=CheckedModel(trained),
                                     model_id=model_meta.model_id)
