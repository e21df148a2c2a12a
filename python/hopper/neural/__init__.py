"""The inverse-dynamics network (section 6.1): training data, torch training, safetensors files.

Loading and evaluating a net needs only numpy (the Rust core reads the file); training needs
torch and safetensors, the ``train`` extra (``pip install 'hopper[train]'``).
"""

from __future__ import annotations

from typing import Any

from .data import DEFAULT_INPUTS, FEATURES, TrainingData, dataset_spec, make_dataset, training_arrays
from .network import SHIPPED_NETS, ModelMismatchWarning, Network, params_hash


def train(data: TrainingData, settings: Any = None, *, progress: bool = True) -> Any:
    """Trains an inverse model (see `hopper.neural.trainer.train`); imports torch on first use."""
    from .trainer import TrainSettings
    from .trainer import train as _train

    return _train(data, settings or TrainSettings(), progress=progress)


__all__ = [
    "ModelMismatchWarning",
    "DEFAULT_INPUTS",
    "FEATURES",
    "Network",
    "SHIPPED_NETS",
    "TrainingData",
    "dataset_spec",
    "make_dataset",
    "params_hash",
    "train",
    "training_arrays",
]
