"""From a trained run to the vehicle: load a run's estimator, predict whole trajectories, a model-input table or one
DVL epoch at a time, with every input checked against what training saw; export it.

    from dvl_deeponet.inference import TrainedEstimator
"""

from .loading import TrainedEstimator

__all__ = ["TrainedEstimator"]
