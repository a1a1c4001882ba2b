"""The source-target model of Tan & Bansal (2018), section "Models"."""

from blockmover.model.model import ModelOutput, SourceTargetModel, build_model

__all__ = ["ModelOutput", "SourceTargetModel", "build_model"]
