"""Web demo: a board of blank blocks, an instruction box, and the model's source and target.

``create_app(predictor, scenes)`` builds a FastAPI app; ``run(...)`` serves it with uvicorn.
The page (``static/index.html``, ``app.js``, ``style.css``) is plain HTML/JS/CSS that loads
nothing from the network.

Routes:

- ``GET /``: the page.
- ``GET /api/health``: ``{"status": "ok", "max_blocks": N, "splits": [...]}``.
- ``GET /api/scenes?split=dev``: ``{"split": "dev", "splits": [...], "ids": [...]}``.
- ``GET /api/scenes/{split}/{index}``: one example ``{"id", "world", "instruction",
  "true_source", "true_target", "split", "index"}``.
- ``POST /api/predict`` with ``{"world": [[x, y, z], ...], "instruction": "..."}``: the
  predictor's dict plus ``elapsed_ms``.

Every error answer is JSON ``{"error": "<readable message>"}``: 400 malformed JSON, 404 unknown
route / split / index, 405 wrong method, 413 body over 64 KB, 415 not ``application/json``, 422 a
body that parses but is not a valid request (or a world the predictor rejects with
``ValueError``), 503 anything else the predictor raises (logged with its traceback, never sent).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Awaitable, Callable, Mapping, MutableMapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator
from starlette.exceptions import HTTPException as StarletteHTTPException

__all__ = [
    "MAX_BLOCKS",
    "MAX_BODY_BYTES",
    "MAX_INSTRUCTION_CHARS",
    "PredictRequest",
    "Predictor",
    "create_app",
    "run",
]

logger = logging.getLogger("blockmover.serve")

STATIC_DIR = Path(__file__).resolve().parent / "static"

MAX_BODY_BYTES = 64 * 1024
MAX_BLOCKS = 20  # hard cap, whatever the predictor claims
MAX_INSTRUCTION_CHARS = 1000
MAX_ABS_XZ = 3.0  # metres; the board is [-1, 1], this leaves room for dragged-off blocks
MAX_Y = 3.0

# The page loads nothing from elsewhere; say so to the browser too.
_SECURITY_HEADERS = [
    (
        b"content-security-policy",
        b"default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; "
        b"connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'",
    ),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
]


class Predictor(Protocol):
    """What the app needs from a model: a block limit and one prediction per request."""

    max_blocks: int

    def predict(self, world: list[list[float]], instruction: str) -> dict:
        """Return at least ``source``, ``source_probs``, ``reference``, ``reference_probs``,
        ``offset``, ``target`` and ``unknown_words``; may raise ``ValueError`` with a message
        for the user."""
        ...


class PredictRequest(BaseModel):
    """Body of ``POST /api/predict``. Validate with ``context={"max_blocks": n}``."""

    model_config = ConfigDict(strict=True, extra="ignore")

    world: list[list[float]]
    instruction: str

    @field_validator("world")
    @classmethod
    def _check_world(cls, world: list[list[float]], info: ValidationInfo) -> list[list[float]]:
        context = info.context or {}
        max_blocks = int(context.get("max_blocks", MAX_BLOCKS))
        if not world:
            raise ValueError(f"world is empty: give 1 to {max_blocks} blocks as [x, y, z]")
        if len(world) > max_blocks:
            raise ValueError(
                f"world has {len(world)} blocks; this model takes at most {max_blocks}"
            )
        for i, block in enumerate(world):
            if len(block) != 3:
                raise ValueError(f"block {i}: expected 3 numbers [x, y, z], got {len(block)}")
            for name, value in zip("xyz", block, strict=True):
                if not math.isfinite(value):
                    raise ValueError(f"block {i}: {name} is not a finite number")
            x, y, z = block
            for name, value in (("x", x), ("z", z)):
                if abs(value) > MAX_ABS_XZ:
                    raise ValueError(
                        f"block {i}: {name} = {value:g} is off the board "
                        f"(|{name}| must be at most {MAX_ABS_XZ:g} m)"
                    )
            if not 0.0 <= y <= MAX_Y:
                raise ValueError(
                    f"block {i}: y = {y:g} is out of range (height must be 0 to {MAX_Y:g} m)"
                )
        return [[float(v) for v in block] for block in world]

    @field_validator("instruction")
    @classmethod
    def _check_instruction(cls, instruction: str) -> str:
        instruction = instruction.strip()
        if not instruction:
            raise ValueError(
                "instruction is empty: type what to do, e.g. 'move the top block left'"
            )
        if len(instruction) > MAX_INSTRUCTION_CHARS:
            raise ValueError(
                f"instruction is too long ({len(instruction)} characters; "
                f"at most {MAX_INSTRUCTION_CHARS})"
            )
        return instruction


class _ApiError(Exception):
    """An answer ``{"error": message}`` with the given status."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


_COORD_NAMES = ("x", "y", "z")


def _describe_validation_errors(errors: Sequence[Mapping[str, Any]]) -> str:
    """Turn pydantic errors into one line a person can act on, e.g. 'block 3, y: ...'."""
    parts = []
    for err in errors[:3]:
        loc = [p for p in err.get("loc", ()) if p not in ("body", "path", "query")]
        msg = str(err.get("msg", "invalid value"))
        msg = msg.removeprefix("Value error, ")
        if len(loc) >= 2 and loc[0] == "world" and isinstance(loc[1], int):
            where = f"block {loc[1]}"
            if len(loc) >= 3 and isinstance(loc[2], int) and 0 <= loc[2] < 3:
                where += f", {_COORD_NAMES[loc[2]]}"
            parts.append(f"{where}: {msg}")
        elif loc and err.get("type") == "value_error":
            parts.append(msg)  # our own messages already name the field
        elif loc:
            parts.append(f"{'.'.join(str(p) for p in loc)}: {msg}")
        else:
            parts.append(msg)
    if len(errors) > 3:
        parts.append(f"and {len(errors) - 3} more")
    return "; ".join(parts)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


def _jsonable(value: Any) -> Any:
    """Plain JSON types from what a predictor may return (numpy / torch scalars and arrays).

    Non-finite floats become ``None`` so the answer stays strict JSON.
    """
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    tolist = getattr(value, "tolist", None)  # numpy arrays/scalars, torch tensors
    if callable(tolist):
        return _jsonable(tolist())
    item = getattr(value, "item", None)
    if callable(item):
        return _jsonable(item())
    raise TypeError(f"cannot send a {type(value).__name__} as JSON")


class _GuardMiddleware:
    """Pure ASGI middleware: security headers on every answer, and a JSON 503 instead of a
    500 page if anything below raises before the answer has started."""

    def __init__(self, app: Callable[..., Awaitable[None]]) -> None:
        self.app = app

    async def __call__(
        self,
        scope: MutableMapping[str, Any],
        receive: Callable[[], Awaitable[MutableMapping[str, Any]]],
        send: Callable[[MutableMapping[str, Any]], Awaitable[None]],
    ) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def send_with_headers(message: MutableMapping[str, Any]) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                message.setdefault("headers", [])
                message["headers"] = list(message["headers"]) + _SECURITY_HEADERS
            await send(message)

        try:
            await self.app(scope, receive, send_with_headers)
        except Exception:
            logger.exception("unhandled error on %s %s", scope.get("method"), scope.get("path"))
            if started:
                raise
            response = _error(503, "the server hit an unexpected error; see its log")
            await response(scope, receive, send_with_headers)


async def _read_body(request: Request, limit: int) -> bytes:
    """The request body, refusing (413) anything over ``limit`` bytes before reading it all."""
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            size = int(declared)
        except ValueError:
            raise _ApiError(400, "Content-Length is not a number") from None
        if size > limit:
            raise _ApiError(413, f"request body is {size} bytes; at most {limit} are accepted")
    chunks = []
    total = 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit:
            raise _ApiError(413, f"request body is over {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def _is_json_content_type(value: str | None) -> bool:
    if not value:
        return False
    media_type = value.split(";", 1)[0].strip().lower()
    return media_type == "application/json" or (
        media_type.startswith("application/") and media_type.endswith("+json")
    )


def create_app(predictor: Predictor, scenes: Mapping[str, Sequence[dict]] | None = None) -> FastAPI:
    """Build the demo app around ``predictor``.

    ``scenes`` maps a split name ("dev", "test") to examples ``{"id", "world", "instruction",
    "true_source", "true_target"}`` that the page can load; ``None`` means the page starts from
    its built-in world only.
    """
    scene_map: dict[str, list[dict]] = {str(k): list(v) for k, v in (scenes or {}).items()}
    max_blocks = max(1, min(MAX_BLOCKS, int(getattr(predictor, "max_blocks", MAX_BLOCKS))))
    predict_lock = threading.Lock()  # models are not assumed thread-safe

    app = FastAPI(
        title="blockmover demo",
        summary="Which block to move, and where, from a free-form instruction.",
        docs_url=None,  # the interactive docs pull scripts from a CDN
        redoc_url=None,
    )
    app.add_middleware(_GuardMiddleware)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        message = exc.detail if isinstance(exc.detail, str) else "request failed"
        if exc.status_code == 404 and message == "Not Found":
            message = f"no such page: {request.url.path}"
        elif exc.status_code == 405:
            message = f"{request.method} is not allowed on {request.url.path}"
        return JSONResponse({"error": message}, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return _error(422, _describe_validation_errors(exc.errors()))

    @app.exception_handler(_ApiError)
    async def _api_error(request: Request, exc: _ApiError) -> JSONResponse:
        return _error(exc.status, exc.message)

    def _split(split: str) -> list[dict]:
        if split not in scene_map:
            available = ", ".join(scene_map) or "none"
            raise _ApiError(404, f"unknown split {split!r}; available: {available}")
        return scene_map[split]

    @app.api_route("/", methods=["GET", "HEAD"], include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    @app.get("/api/health")
    async def health() -> dict:
        """Liveness, the block limit and the splits that can be loaded."""
        return {"status": "ok", "max_blocks": max_blocks, "splits": list(scene_map)}

    @app.get("/api/scenes")
    async def list_scenes(split: str | None = None) -> dict:
        """Ids of one split's examples (the first split when none is named)."""
        if split is None:
            split = "dev" if "dev" in scene_map else next(iter(scene_map), None)
        ids = [] if split is None else [str(s.get("id", i)) for i, s in enumerate(_split(split))]
        return {"split": split, "splits": list(scene_map), "ids": ids}

    @app.get("/api/scenes/{split}/{index}")
    async def get_scene(split: str, index: int) -> JSONResponse:
        """One example: its world, instruction and true source and target."""
        examples = _split(split)
        if not 0 <= index < len(examples):
            raise _ApiError(
                404, f"split {split!r} has {len(examples)} examples; index {index} is out of range"
            )
        scene = _jsonable(dict(examples[index]))
        scene.setdefault("id", str(index))
        scene.update(split=split, index=index)
        return JSONResponse(scene)

    def _predict_locked(world: list[list[float]], instruction: str) -> tuple[Any, float]:
        with predict_lock:
            start = time.perf_counter()
            result = predictor.predict(world, instruction)
            return result, (time.perf_counter() - start) * 1000.0

    @app.post(
        "/api/predict",
        openapi_extra={
            "requestBody": {
                "required": True,
                "content": {"application/json": {"schema": PredictRequest.model_json_schema()}},
            }
        },
    )
    async def predict(request: Request) -> JSONResponse:
        """Predict the source block and the target position for one world and instruction."""
        # The body is read by hand so that its size is capped before it is parsed.
        body = await _read_body(request, MAX_BODY_BYTES)
        if not _is_json_content_type(request.headers.get("content-type")):
            raise _ApiError(415, "send the request as JSON (Content-Type: application/json)")
        try:
            data = json.loads(body.decode("utf-8"), parse_constant=_reject_constant)
        except UnicodeDecodeError:
            raise _ApiError(400, "request body is not UTF-8 text") from None
        except RecursionError:
            raise _ApiError(400, "request body is not valid JSON: nested too deeply") from None
        except ValueError as exc:
            raise _ApiError(400, f"request body is not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise _ApiError(
                422, 'send a JSON object {"world": [[x, y, z], ...], "instruction": "..."}'
            )
        try:
            req = PredictRequest.model_validate(data, context={"max_blocks": max_blocks})
        except ValidationError as exc:
            raise _ApiError(422, _describe_validation_errors(exc.errors())) from None

        try:
            result, elapsed_ms = await run_in_threadpool(
                _predict_locked, req.world, req.instruction
            )
        except ValueError as exc:
            raise _ApiError(422, str(exc) or "the model cannot take this world") from None
        except Exception:
            logger.exception("predictor failed on %d blocks, %r", len(req.world), req.instruction)
            raise _ApiError(503, "the model failed on this request; see the server log") from None
        try:
            if not isinstance(result, Mapping):
                raise TypeError(f"predictor returned a {type(result).__name__}, not a dict")
            answer = _jsonable(result)
        except TypeError:
            logger.exception("predictor returned something that is not JSON")
            raise _ApiError(503, "the model gave an answer that cannot be sent") from None
        answer["elapsed_ms"] = round(elapsed_ms, 2)
        return JSONResponse(answer)

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app


def run(
    predictor: Predictor,
    scenes: Mapping[str, Sequence[dict]] | None = None,
    host: str = "127.0.0.1",
    port: int = 8000,
) -> None:
    """Serve the demo with uvicorn until interrupted."""
    import uvicorn

    uvicorn.run(create_app(predictor, scenes), host=host, port=port, log_level="info")
