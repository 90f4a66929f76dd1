"""From a trained run to the vehicle: load a run's estimator, predict whole trajectories, a model-input table or one
DVL epoch at a time, with every input checked against what training saw; export it.

    from dvl_deeponet.inference import TrainedEstimator

`TrainedEstimator` (loading) is the loaded estimator; its parts receive it through trajectories.LoadedEstimator:
`TrajectoryPredictor` (trajectories), `ModelInputTable` (table) and `StreamingEstimator` (stream); guards holds
what an input may be, export the TorchScript and ONNX files.
"""

from .loading import TrainedEstimator

__all__ = ["TrainedEstimator"]
