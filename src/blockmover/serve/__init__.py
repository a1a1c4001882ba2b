"""Web demo: a board of blank blocks, an instruction box, and the model's source and target.

``create_app(predictor, scenes)`` (in `app.py`) builds the FastAPI app; ``run(...)`` serves it
with uvicorn. The request and answer bodies are the pydantic models of `schemas.py`.
"""

from blockmover.serve.app import (
    BODY_TIMEOUT,
    LOOPBACK_HOSTS,
    MAX_BODY_BYTES,
    Predictor,
    allowed_hosts,
    create_app,
    run,
    scene_examples_for_page,
)
from blockmover.serve.schemas import MAX_INSTRUCTION_CHARS, PredictRequest, PredictResponse

__all__ = [
    "BODY_TIMEOUT",
    "LOOPBACK_HOSTS",
    "MAX_BODY_BYTES",
    "MAX_INSTRUCTION_CHARS",
    "PredictRequest",
    "PredictResponse",
    "Predictor",
    "allowed_hosts",
    "create_app",
    "run",
    "scene_examples_for_page",
]
