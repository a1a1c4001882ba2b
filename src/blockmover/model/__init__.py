"""The models (section "Models"): the paper's source-target model and the Bisk et al. baselines.

Modules in reading order: `output` (what every model returns, the family contract), `encoders`,
`attention` (the attention registry), `heads`, `model` (SourceTargetModel, NonJointModel),
`baselines` (Bisk et al. 2016), `registry` (`build_model`, keyed by `model.kind`).
"""

from blockmover.model.model import SourceTargetModel
from blockmover.model.output import ModelFamily, ModelOutput
from blockmover.model.registry import MODELS, build_model

__all__ = ["MODELS", "ModelFamily", "ModelOutput", "SourceTargetModel", "build_model"]
