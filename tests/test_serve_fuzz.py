"""A Schemathesis fuzz of the demo server's OpenAPI schema, in process (ASGI), positive and
negative cases with Schemathesis's default checks: no 5xx, every status and body as the schema
says, valid data accepted, invalid data refused. Bounded so that it stays within ~30 s."""

from __future__ import annotations

import pytest
from conftest import FakePredictor
from hypothesis import HealthCheck, settings
from test_serve_api import SCENES
from toys import SENTENCES, tiny_config

from blockmover.api import BlockMover, DictPredictor
from blockmover.data import Vocab
from blockmover.model import build_model
from blockmover.predict import TrainedModel
from blockmover.serve import LOOPBACK_HOSTS, create_app


def _fuzzed_app(predictor):
    # Schemathesis's in-process client sends Host: testserver: the name this server allows.
    return create_app(predictor, SCENES, hosts=[*LOOPBACK_HOSTS, "testserver"])


def _tiny_model() -> DictPredictor:
    """A tiny untrained dual-attention model: the real feature, tokenizer and model code."""
    cfg = tiny_config("dual")
    vocab = Vocab.build(SENTENCES)
    model = build_model(cfg.model, len(vocab)).eval()
    return DictPredictor(BlockMover([TrainedModel(None, cfg, vocab, model, 0)]))  # type: ignore[arg-type]


schemathesis = pytest.importorskip("schemathesis")
from schemathesis.specs.openapi.checks import positive_data_acceptance  # noqa: E402

fuzz_schema = schemathesis.openapi.from_asgi("/openapi.json", _fuzzed_app(FakePredictor()))
model_schema = schemathesis.openapi.from_asgi("/openapi.json", _fuzzed_app(_tiny_model()))


def _call_and_validate(case) -> None:
    """Schemathesis's default checks; a body whose `labels` do not count the world's blocks is
    refused with a 4xx, the one exception to "schema-valid data is accepted": a JSON schema
    cannot tie one array's length to another's, and the server rightly refuses 3 labels for 2
    blocks (tested in test_serve_api)."""
    body = case.body
    if (
        isinstance(body, dict)
        and isinstance(body.get("labels"), list)
        and isinstance(body.get("world"), list)
        and len(body["labels"]) != len(body["world"])
    ):
        response = case.call_and_validate(excluded_checks=[positive_data_acceptance])
        assert 400 <= response.status_code < 500
    else:
        case.call_and_validate()


@fuzz_schema.include(path="/api/predict").parametrize()
@settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck))
def test_fuzz_predict(case) -> None:
    """No 5xx, every answer's status and body in the schema, valid data accepted, invalid data
    refused (Schemathesis's default checks, positive and negative cases)."""
    _call_and_validate(case)


@fuzz_schema.include(path_regex="^/api/(health|scenes)").parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_fuzz_read_routes(case) -> None:
    case.call_and_validate()


@model_schema.include(path="/api/predict").parametrize()
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
def test_fuzz_predict_with_a_real_model(case) -> None:
    """Any valid world and text (any Unicode the schema allows) through the real model code."""
    _call_and_validate(case)
