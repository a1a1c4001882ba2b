"""The demo app: FastAPI routes around a predictor, and the page in ``static/``.

Routes:

- ``GET /``: the page (plain HTML/JS/CSS that loads nothing from the network).
- ``GET /api/health``: ``{"status": "ok", "max_blocks": N, "splits": [...]}``, the board's
  geometry from `blockmover.constants` (``block_length``, ``table_y``, ``board_half_extent``),
  which the page draws with, the read-outs a request may name (``readouts``) and the one used
  when it names none (``readout``: the predictor's, null if it does not say).
- ``GET /api/scenes?split=dev``: ``{"split": "dev", "splits": [...], "ids": [...]}``.
- ``GET /api/scenes/{split}/{index}``: one example ``{"id", "world", "instruction",
  "true_source", "true_target", "split", "index"}``.
- ``POST /api/predict`` with a `PredictRequest`: a `PredictResponse`, with the raw ``target``
  and the ``placed_target`` beside it; the request's optional ``readout`` (``expectation``,
  ``most-probable`` or ``grid``) chooses how the target is read.

Every error answer is JSON ``{"error": "<readable message>"}``, and the OpenAPI schema
(``/openapi.json``) lists each of them. FastAPI's defaults would answer 422 to most of these; the
page and scripts rely on: 400 malformed or non-strict JSON (NaN, Infinity), bad UTF-8, or a
``Host`` header this server does not answer to; 404 unknown route / split / index; 405 wrong
method; 408 a body that does not arrive within the body timeout (10 s by default); 413 body over
64 KB; 415 not ``application/json``; 422 a body that parses but is not a valid request (the world
check of `blockmover.worlds`, the instruction's rules, or a world the predictor rejects with
``ValueError``); 503 anything else the predictor raises or an answer that is not finite JSON
(logged, never sent).

The ``Host`` check closes DNS rebinding (a page on another site whose name is made to resolve to
127.0.0.1 would otherwise talk to this server as if it were the user): only the loopback names
``localhost``, ``127.0.0.1`` and ``[::1]`` (any port) are answered, plus the names `create_app` is
given (``serve`` adds a non-loopback ``--host`` and each ``--allow-host``).

An instruction holding a lone UTF-16 surrogate (JSON ``"\\ud800"``) is a 422 naming it rather than
text silently changed: such a string is not Unicode text, and the answer echoes the words.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import re
import time
from collections.abc import Awaitable, Callable, Iterable, Mapping, MutableMapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol, get_args

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from blockmover.constants import BLOCK_LENGTH, BOARD_HALF_EXTENT, MAX_BLOCKS, TABLE_Y
from blockmover.serve.schemas import (
    ErrorResponse,
    PredictRequest,
    PredictResponse,
    Readout,
    describe_errors,
)
from blockmover.worlds import check_labels, check_world

logger = logging.getLogger("blockmover.serve")

STATIC_DIR = Path(__file__).resolve().parent / "static"
MAX_BODY_BYTES = 64 * 1024
BODY_TIMEOUT = 10.0  # seconds for the whole body of a request to arrive
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "[::1]")
JSON_ROUTES = ("/api/predict",)  # the routes that take a body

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

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]


class Predictor(Protocol):
    """What the app needs from a model: a block limit and one prediction per request."""

    max_blocks: int

    def predict(self, world: list[list[float]], instruction: str) -> dict:
        """Return plain JSON types with at least `PredictResponse`'s fields; may raise
        ``ValueError`` with a message for the user. A request with block labels calls it with
        the keyword ``labels`` too, one that names a read-out with ``readout``
        (``"expectation"``, ``"most-probable"`` or ``"grid"``)."""
        ...


class _ApiError(Exception):
    """An answer ``{"error": message}`` with the given status."""

    def __init__(self, status: int, message: str, close: bool = False) -> None:
        super().__init__(message)
        self.status, self.message, self.close = status, message, close


class _ClientGone(Exception):
    """The client closed the connection before its body arrived: nobody is left to answer."""


class _ErrorJSON(JSONResponse):
    """ASCII JSON: a message quoting what a client sent always encodes."""

    def render(self, content: Any) -> bytes:
        return json.dumps(content, ensure_ascii=True, separators=(",", ":")).encode("ascii")


def _error(status: int, message: str, close: bool = False) -> JSONResponse:
    # close: the rest of the body was never read, so the connection cannot carry another request.
    headers = {"connection": "close"} if close else None
    return _ErrorJSON({"error": message}, status_code=status, headers=headers)


_HOST_NAME = re.compile(r"[a-z0-9_]([a-z0-9_-]*[a-z0-9_])?(\.[a-z0-9_]([a-z0-9_-]*[a-z0-9_])?)*")


def host_name(name: str) -> str:
    """A host name or IP address as the ``Host`` header spells it: lower case, no trailing dot,
    an IPv6 address in brackets. ValueError if it is not one (a port, a scheme, a path)."""
    text = name.strip().lower().removesuffix(".")
    try:
        address = ipaddress.ip_address(text.removeprefix("[").removesuffix("]"))
    except ValueError:
        if _HOST_NAME.fullmatch(text):
            return text
        raise ValueError(
            f"{name!r} is not a host name or IP address; give one without a scheme, port or "
            "path, e.g. demo.example.org or 192.168.1.20"
        ) from None
    return f"[{address}]" if address.version == 6 else str(address)


def allowed_hosts(bind: str = "127.0.0.1", extra: Iterable[str] = ()) -> tuple[str, ...]:
    """The ``Host`` names a server bound to ``bind`` answers to: the loopback names, ``bind``
    itself unless it is a wildcard (0.0.0.0, ::, which no client types), and ``extra``."""
    names = list(LOOPBACK_HOSTS)
    if bind.strip() not in ("", "0.0.0.0", "::", "[::]"):
        names.append(host_name(bind))
    names += [host_name(name) for name in extra]
    return tuple(dict.fromkeys(names))


_HOST_HEADER = re.compile(r"(\[[0-9a-f:.]*\]|[^:\[\]]*)(?::[0-9]*)?")


def _request_host(header: str) -> str:
    """The name part of a ``Host`` header value (``[::1]:8000`` -> ``[::1]``); a value that is
    not NAME[:PORT] comes back whole, which no allowed name equals."""
    header = header.strip().lower()
    match = _HOST_HEADER.fullmatch(header)
    return match.group(1).removesuffix(".") if match else header


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


def _is_json(content_type: str | None) -> bool:
    media = (content_type or "").split(";", 1)[0].strip().lower()
    return media == "application/json" or (
        media.startswith("application/") and media.endswith("+json")
    )


async def _strict_json_body(
    headers: Mapping[str, str], receive: Receive, limit: int, timeout: float
) -> bytes:
    """The body of a JSON route, or an `_ApiError`: 415 not JSON, 413 over `limit` bytes
    (refused by Content-Length before reading), 408 not all there within `timeout` seconds,
    400 not strict UTF-8 JSON; `_ClientGone` if the client leaves first."""
    if not _is_json(headers.get("content-type")):
        raise _ApiError(415, "send the request as JSON (Content-Type: application/json)")
    declared = headers.get("content-length")
    if declared is not None and not declared.isdigit():
        raise _ApiError(400, "Content-Length is not a number", close=True)
    if declared is not None and int(declared) > limit:
        raise _ApiError(
            413, f"request body is {declared} bytes; at most {limit} are accepted", close=True
        )
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    body = b""
    while True:
        try:
            message = await asyncio.wait_for(receive(), max(0.0, deadline - loop.time()))
        except asyncio.TimeoutError:
            raise _ApiError(
                408,
                f"request body did not arrive within {timeout:g} s "
                f"({len(body)} of {declared or 'an unknown number of'} bytes came)",
                close=True,
            ) from None
        if message["type"] == "http.disconnect":
            raise _ClientGone
        body += message.get("body", b"")
        if len(body) > limit:
            raise _ApiError(413, f"request body is over {limit} bytes", close=True)
        if not message.get("more_body", False):
            break
    try:
        json.loads(body.decode("utf-8"), parse_constant=_reject_constant)
    except UnicodeDecodeError:
        raise _ApiError(400, "request body is not UTF-8 text") from None
    except RecursionError:
        raise _ApiError(400, "request body is not valid JSON: nested too deeply") from None
    except ValueError as exc:
        raise _ApiError(400, f"request body is not valid JSON: {exc}") from None
    return body


class _GuardMiddleware:
    """Pure ASGI middleware: the ``Host`` check (400); security headers on every answer; the body
    of a JSON route read within a time limit and checked (`_strict_json_body`) before FastAPI
    parses it; a JSON 503 instead of a 500 page if anything below raises before the answer has
    started."""

    def __init__(
        self,
        app: Callable[[Scope, Receive, Send], Awaitable[None]],
        hosts: Sequence[str] = LOOPBACK_HOSTS,
        body_timeout: float = BODY_TIMEOUT,
    ) -> None:
        self.app, self.hosts, self.body_timeout = app, frozenset(hosts), body_timeout
        self.hosts_text = ", ".join(hosts)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def send_with_headers(message: MutableMapping[str, Any]) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                message["headers"] = list(message.get("headers", [])) + _SECURITY_HEADERS
            await send(message)

        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        host = _request_host(headers.get("host", ""))
        if host not in self.hosts:
            shown = headers.get("host", "")[:100]
            message = (
                f"this server does not answer to the Host {shown!r}; it answers to "
                f"{self.hosts_text} (start it with --allow-host NAME to add a name)"
                if shown
                else "the request has no Host header"
            )
            await _error(400, message)(scope, receive, send_with_headers)
            return
        if scope["method"] == "POST" and scope["path"] in JSON_ROUTES:
            try:
                body = await _strict_json_body(headers, receive, MAX_BODY_BYTES, self.body_timeout)
            except _ClientGone:
                logger.info("client left before sending its whole body")
                return
            except _ApiError as exc:
                response = _error(exc.status, exc.message, close=exc.close)
                await response(scope, receive, send_with_headers)
                return
            replayed = False

            async def receive_body() -> MutableMapping[str, Any]:
                nonlocal replayed
                if replayed:
                    return await receive()
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}

            receive = receive_body
        try:
            await self.app(scope, receive, send_with_headers)
        except Exception:
            logger.exception("unhandled error on %s %s", scope.get("method"), scope.get("path"))
            if started:
                raise
            response = _error(503, "the server hit an unexpected error; see its log")
            await response(scope, receive, send_with_headers)


_ANSWERS = {
    400: "Malformed or non-strict JSON, bad UTF-8, or a Host this server does not answer to",
    404: "No such route, split or example",
    408: "The request body did not arrive within the body timeout",
    413: "The request body is over 64 KB",
    415: "The request body is not application/json",
    422: "A well-formed body that is not a valid request (the message says which field)",
    503: "The model failed, or gave an answer that cannot be sent",
}


def _answers(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI entries for the error answers a route gives: all are `ErrorResponse`."""
    return {s: {"model": ErrorResponse, "description": _ANSWERS[s]} for s in statuses}


def _one_intra_op_thread() -> None:
    """The prediction thread's setup: one instruction is a few small matrix products, for which
    a second OpenMP thread costs more than it gives (and, from a non-main thread, far more)."""
    import torch

    torch.set_num_threads(1)


def create_app(
    predictor: Predictor,
    scenes: Mapping[str, Sequence[dict]] | None = None,
    *,
    hosts: Sequence[str] = LOOPBACK_HOSTS,
    body_timeout: float = BODY_TIMEOUT,
    scenes_note: str = "",
) -> FastAPI:
    """Build the demo app around ``predictor``.

    ``scenes`` maps a split name ("dev", "test") to examples ``{"id", "world", "instruction",
    "true_source", "true_target"}`` that the page can load; ``None`` means the page starts from
    its built-in world only. ``hosts``: the ``Host`` names answered (`allowed_hosts` builds them
    from a bind address); ``body_timeout``: seconds a request body may take to arrive;
    ``scenes_note``: why there are no scenes (shown by the page), when there are none.
    """
    if not body_timeout > 0:
        raise ValueError(f"the body timeout is a number of seconds above 0, not {body_timeout}")
    scene_map: dict[str, list[dict]] = {str(k): list(v) for k, v in (scenes or {}).items()}
    max_blocks = max(1, min(MAX_BLOCKS, int(getattr(predictor, "max_blocks", MAX_BLOCKS))))
    default_readout = getattr(predictor, "readout", None)
    default_readout = default_readout if isinstance(default_readout, str) else None
    # Every prediction runs on this one thread, models not being assumed thread-safe, and with
    # one intra-op thread: from a thread other than the one that loaded the model, torch's
    # two-thread OpenMP regions make a prediction about 2x slower (on 2 cores: 5.9-6.1 ms
    # against 3.1-3.2 ms at one thread; `benchmarks/predict_threads.py`).
    predict_thread = ThreadPoolExecutor(
        max_workers=1, thread_name_prefix="blockmover-predict", initializer=_one_intra_op_thread
    )

    app = FastAPI(
        title="blockmover demo",
        summary="Which block to move, and where, from a free-form instruction.",
        docs_url=None,  # the interactive docs pull scripts from a CDN
        redoc_url=None,
    )
    app.add_middleware(
        _GuardMiddleware, hosts=[host_name(h) for h in hosts], body_timeout=body_timeout
    )

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        message = exc.detail if isinstance(exc.detail, str) else "request failed"
        if exc.status_code == 404 and message == "Not Found":
            message = f"no such page: {request.url.path}"
        elif exc.status_code == 405:
            message = f"{request.method} is not allowed on {request.url.path}"
        response = _error(exc.status_code, message)
        response.headers.update(exc.headers or {})
        return response

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return _error(422, describe_errors(exc.errors()))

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

    @app.get("/api/health", responses=_answers(400))
    async def health() -> dict:
        """Liveness, the block limit, the splits that can be loaded and the board's geometry."""
        return {
            "status": "ok",
            "max_blocks": max_blocks,
            "splits": list(scene_map),
            "block_length": BLOCK_LENGTH,
            "table_y": TABLE_Y,
            "board_half_extent": BOARD_HALF_EXTENT,
            "readouts": list(get_args(Readout)),
            "readout": default_readout,
            "scenes_note": scenes_note,
        }

    @app.get("/api/scenes", responses=_answers(400, 404, 422))
    async def list_scenes(split: str | None = None) -> dict:
        """Ids of one split's examples (the first split when none is named)."""
        if split is None:
            split = "dev" if "dev" in scene_map else next(iter(scene_map), None)
        ids = [] if split is None else [str(s.get("id", i)) for i, s in enumerate(_split(split))]
        return {"split": split, "splits": list(scene_map), "ids": ids}

    @app.get("/api/scenes/{split}/{index}", responses=_answers(400, 404, 422))
    async def get_scene(split: str, index: int) -> dict:
        """One example: its world, instruction and true source and target."""
        examples = _split(split)
        if not 0 <= index < len(examples):
            raise _ApiError(
                404, f"split {split!r} has {len(examples)} examples; index {index} is out of range"
            )
        return {"id": str(index), **examples[index], "split": split, "index": index}

    def _predict_timed(
        world: list[list[float]], instruction: str, labels: list[str] | None, readout: str | None
    ) -> tuple[Any, float]:
        start = time.perf_counter()
        # Only a request that gives labels or names a read-out passes them: a predictor without
        # those keywords still answers every other request.
        asked: dict[str, Any] = {} if readout is None else {"readout": readout}
        if labels is not None:
            asked["labels"] = labels
        result = predictor.predict(world, instruction, **asked)
        return result, (time.perf_counter() - start) * 1000.0

    @app.post(
        "/api/predict",
        response_model=PredictResponse,
        responses=_answers(400, 408, 413, 415, 422, 503),
    )
    async def predict(request: PredictRequest) -> JSONResponse:
        """Predict the source block and the target position for one world and instruction."""
        try:
            check_world(request.world, max_blocks)
            labels = check_labels(request.labels, len(request.world))
        except ValueError as exc:
            raise _ApiError(422, str(exc)) from None
        try:
            result, elapsed_ms = await asyncio.get_running_loop().run_in_executor(
                predict_thread,
                _predict_timed,
                request.world,
                request.instruction,
                labels,
                request.readout,
            )
        except ValueError as exc:
            raise _ApiError(422, str(exc) or "the model cannot take this world") from None
        except Exception:
            logger.exception(
                "predictor failed on %d blocks, %r", len(request.world), request.instruction
            )
            raise _ApiError(503, "the model failed on this request; see the server log") from None
        try:
            answer = PredictResponse.model_validate({**result, "elapsed_ms": round(elapsed_ms, 2)})
            return JSONResponse(answer.model_dump())  # renders with allow_nan=False
        except (TypeError, ValueError, ValidationError):
            logger.exception("predictor gave an answer that is not finite JSON")
            raise _ApiError(503, "the model gave an answer that cannot be sent") from None

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    default_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        """FastAPI's schema, with the world's block limit this predictor takes."""
        if app.openapi_schema is None:
            schema = default_openapi()
            world = schema["components"]["schemas"]["PredictRequest"]["properties"]["world"]
            world["maxItems"] = max_blocks
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


PAGE_SPLITS = {
    "dev": ("dev", "blank"),
    "test": ("test", "blank"),
    "labeled-dev": ("dev", "labeled"),
    "labeled-test": ("test", "labeled"),
}
"""The page's scene lists: name -> (split, dataset)."""


def scene_examples_for_page(data_dir: str | Path | None = None) -> dict[str, list[dict]]:
    """Dev and test examples of both datasets in the form the page loads (a labeled example
    carries its blocks' `labels`)."""
    from blockmover.data import load_split

    return {
        name: [
            {
                "id": f"{ex.scene}/{ex.start}/{ex.note}",
                "world": ex.world.tolist(),
                "instruction": ex.instruction,
                "true_source": ex.source,
                "true_target": ex.target.tolist(),
                **({"labels": list(ex.labels)} if ex.labels is not None else {}),
            }
            for ex in load_split(split, data_dir, dataset)
        ]
        for name, (split, dataset) in PAGE_SPLITS.items()
    }


def run(
    predictor: Predictor,
    scenes: Mapping[str, Sequence[dict]] | None = None,
    host: str = "127.0.0.1",
    port: int = 8000,
    *,
    allow_hosts: Iterable[str] = (),
    body_timeout: float = BODY_TIMEOUT,
    scenes_note: str = "",
) -> None:
    """Serve the demo with uvicorn until interrupted; `allowed_hosts(host, allow_hosts)` are the
    ``Host`` names it answers to."""
    import uvicorn

    app = create_app(
        predictor,
        scenes,
        hosts=allowed_hosts(host, allow_hosts),
        body_timeout=body_timeout,
        scenes_note=scenes_note,
    )
    uvicorn.run(app, host=host, port=port, log_level="info")
