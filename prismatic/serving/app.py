"""The policy server's FastAPI app: ``POST /act`` as in SPEC §6, ``GET /health``, ``GET /metadata``.

``POST /act`` takes ``{"image": <json_numpy uint8 H x W x 3>, "instruction": str, "unnorm_key": optional str}``
(plus ``image_wrist`` and ``proprio`` for models that take a wrist camera / the robot state, as ``/metadata``'s
``inputs`` say) and answers the action as a JSON array of floats, so clients written for the released server
(``json_numpy.patch(); requests.post(url, json=payload)``) work unchanged; the release's ``{"encoded": "<that JSON
as a string>"}`` wrapping is accepted too. Unlike the release (which answers every failure with the bare string
"error"), each bad request gets a 4xx and a JSON body ``{"error": "<the problem and the fix>"}``, and the server keeps
serving. With an ``api_key``, ``/act`` and ``/metadata`` need it in ``X-API-Key`` (or ``Authorization: Bearer``).
"""

from __future__ import annotations

import asyncio
import binascii
import hmac
import json
import logging
from typing import Any

import json_numpy
import numpy as np
try:
    from fastapi import FastAPI, Request
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse
    from starlette.concurrency import run_in_threadpool
    from starlette.exceptions import HTTPException as StarletteHTTPException
except ImportError as exc:  # the core install is the training library
    raise ImportError(f"the policy server needs FastAPI and uvicorn ({exc.name} is missing): "
                      f"pip install -e '.[serve]'") from exc

from prismatic.serving.policy import Policy, PolicyBusyError, check_image

logger = logging.getLogger(__name__)

API_KEY_HEADER = "X-API-Key"
DEFAULT_MAX_BODY_BYTES = 20 * 1024 * 1024  # fits a 2048 x 2048 frame in json_numpy's base64
DEFAULT_MAX_IMAGE_SIDE = 2048
DEFAULT_MAX_INSTRUCTION_CHARS = 1000
#: A body over the limit is read (and dropped) up to this many times the limit, so the client gets to see the 413;
#: beyond it the connection is cut.
DRAIN_FACTOR = 4
ACT_SCHEMA = ('{"image": <json_numpy-encoded uint8 array H x W x 3>, "instruction": <str>, '
              '"unnorm_key": <optional str>, "image_wrist": <the same, for models with a wrist camera>, '
              '"proprio": <list of floats, for models with a state input>}')


class ApiError(Exception):
    """A request the server refuses: HTTP ``status`` with ``{"error": message}``."""

    def __init__(self, status: int, message: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status, self.message, self.headers = status, message, headers


def error_response(status: int, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(status_code=status, content={"error": message}, headers=headers)


def create_app(
    policy: Policy,
    api_key: str | None = None,
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
    max_image_side: int = DEFAULT_MAX_IMAGE_SIDE,
    max_instruction_chars: int = DEFAULT_MAX_INSTRUCTION_CHARS,
    request_timeout_s: float = 60.0,
) -> FastAPI:
    """The server app around ``policy``. ``api_key`` (when set) guards ``/act`` and ``/metadata``; ``/health``
    stays open for liveness probes and says nothing about the model."""
    app = FastAPI(title="OpenVLA policy server", docs_url=None, redoc_url=None, openapi_url=None)
    app.state.policy = policy

    def check_auth(request: Request) -> None:
        if api_key is None:
            return
        given = request.headers.get(API_KEY_HEADER)
        if given is None:
            scheme, _, token = request.headers.get("Authorization", "").partition(" ")
            given = token.strip() if scheme.lower() == "bearer" else None
        if given is None or not hmac.compare_digest(given.encode(), api_key.encode()):
            raise ApiError(401, f"missing or wrong API key: send it in the {API_KEY_HEADER} header "
                                "(or as 'Authorization: Bearer <key>')", {"WWW-Authenticate": "Bearer"})

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        logger.info("%s %s -> %d: %s", request.method, request.url.path, exc.status, exc.message)
        return error_response(exc.status, exc.message, exc.headers)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        hint = "endpoints: POST /act, GET /health, GET /metadata"
        return error_response(exc.status_code, f"{exc.detail} ({request.method} {request.url.path}); {hint}")

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return error_response(422, f"invalid request: {exc.errors()}")

    @app.exception_handler(Exception)
    async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
        logger.exception("internal error on %s %s", request.method, request.url.path)
        return error_response(500, f"internal server error ({type(exc).__name__}: {exc}); the server keeps serving")

    @app.get("/health")
    async def health() -> dict[str, Any]:
        return {"status": "ok"}

    @app.get("/metadata")
    async def metadata(request: Request) -> dict[str, Any]:
        check_auth(request)
        return {
            **policy.metadata(),
            "api_key_required": api_key is not None,
            "api_key_header": API_KEY_HEADER,
            "max_body_bytes": max_body_bytes,
            "max_image_side": max_image_side,
            "act_request": ACT_SCHEMA,
            "act_response": ("JSON array of action_dim floats (un-normalized with unnorm_key's statistics); "
                             "for action_chunk K > 1 an array of K such arrays, to execute in order"),
        }

    @app.post("/act")
    async def act(request: Request) -> JSONResponse:
        check_auth(request)
        body = await read_body(request, max_body_bytes)
        image, instruction, unnorm_key, extra = await run_in_threadpool(
            parse_act_request, body, policy, max_image_side, max_instruction_chars
        )
        try:
            future = policy.submit(image, instruction, unnorm_key, **extra)
        except PolicyBusyError as exc:
            raise ApiError(503, f"server busy: {exc}", {"Retry-After": "1"}) from None
        try:
            action = await asyncio.wait_for(asyncio.wrap_future(future), timeout=request_timeout_s)
        except asyncio.TimeoutError:
            raise ApiError(504, f"no action within {request_timeout_s:g} s; the server is overloaded") from None
        return JSONResponse(content=np.asarray(action, dtype=np.float64).tolist())

    return app


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, or 413 when it exceeds ``limit`` bytes (checked on the header and while streaming)."""
    declared = request.headers.get("content-length")
    too_big = ApiError(413, f"request body over the limit of {limit} bytes; send a smaller image (the model sees "
                            "224 x 224) or start the server with a larger --max_body_bytes")
    if declared is not None:
        try:
            declared_bytes = int(declared)
        except ValueError:
            raise ApiError(400, f"invalid Content-Length header {declared!r}") from None
        if declared_bytes > DRAIN_FACTOR * limit:
            raise too_big
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > DRAIN_FACTOR * limit:
            raise too_big
        if size <= limit:
            chunks.append(chunk)
    if size > limit:
        raise too_big
    return b"".join(chunks)


def parse_act_request(
    body: bytes, policy: Policy, max_image_side: int, max_instruction_chars: int
) -> tuple[np.ndarray, str, str, dict[str, Any]]:
    """Decode and validate a ``/act`` body; returns ``(image, instruction, unnorm_key, {image_wrist, proprio})``
    or raises ``ApiError``."""
    if not body.strip():
        raise ApiError(400, f"empty request body; POST /act expects JSON {ACT_SCHEMA}")
    payload = _loads(body)
    if isinstance(payload, dict) and "encoded" in payload:  # the release's double-encoded form
        if not isinstance(payload["encoded"], str):
            raise ApiError(422, f"'encoded' must be a string holding the JSON request, got "
                                f"{type(payload['encoded']).__name__}")
        payload = _loads(payload["encoded"].encode())
    if not isinstance(payload, dict):
        raise ApiError(400, f"request body must be a JSON object, got a JSON {type(payload).__name__}; "
                            f"send {ACT_SCHEMA}")
    missing = [k for k in ("image", "instruction") if k not in payload]
    if missing:
        raise ApiError(422, f"missing field(s) {missing}; POST /act expects {ACT_SCHEMA}")
    instruction, unnorm_key = payload["instruction"], payload.get("unnorm_key")
    if not isinstance(instruction, str):
        raise ApiError(422, f"'instruction' must be a string, got {type(instruction).__name__}; "
                            "send the task in words, e.g. \"pick up the red block\"")
    if not instruction.strip():
        raise ApiError(422, "'instruction' is empty; send the task in words, e.g. \"pick up the red block\"")
    if len(instruction) > max_instruction_chars:
        raise ApiError(422, f"'instruction' has {len(instruction)} characters, over the limit of "
                            f"{max_instruction_chars}; send a shorter task description")
    if unnorm_key is not None and not isinstance(unnorm_key, str):
        raise ApiError(422, f"'unnorm_key' must be a string or null, got {type(unnorm_key).__name__}; "
                            f"valid keys: {policy.unnorm_keys}")
    image = payload["image"]
    for name in ("image", "image_wrist"):
        if payload.get(name) is None:
            continue
        try:
            check_image(payload[name])
        except ValueError as exc:
            raise ApiError(422, f"bad {name!r}: {exc}") from None
        if max(payload[name].shape[:2]) > max_image_side:
            raise ApiError(413, f"bad {name!r}: {payload[name].shape[0]} x {payload[name].shape[1]} exceeds the "
                                f"limit of {max_image_side} pixels a side; resize it first (the model sees 224 x 224)")
    try:
        wrist, proprio = policy.check_inputs(payload.get("image_wrist"), payload.get("proprio"))
    except ValueError as exc:
        raise ApiError(422, f"{exc}; this model's inputs: {policy.inputs}") from None
    try:
        key = policy.resolve_unnorm_key(unnorm_key)
    except (ValueError, KeyError) as exc:
        raise ApiError(422, f"bad 'unnorm_key': {exc}") from None
    return image, instruction, key, {"image_wrist": wrist, "proprio": proprio}


def _loads(body: bytes) -> Any:
    """JSON with json_numpy's arrays decoded (without patching the ``json`` module for the whole process)."""
    try:
        return json_numpy.loads(body)
    except json.JSONDecodeError as exc:
        raise ApiError(400, f"malformed JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}); "
                            f"send {ACT_SCHEMA}") from None
    except UnicodeDecodeError:
        raise ApiError(400, "request body is not UTF-8 JSON; send a JSON object") from None
    except RecursionError:
        raise ApiError(400, "JSON nested too deeply; send a flat JSON object") from None
    except (binascii.Error, ValueError, TypeError, KeyError, IndexError) as exc:
        raise ApiError(400, f"an array could not be decoded from json_numpy's encoding ({type(exc).__name__}: "
                            f"{exc}); encode it with json_numpy (json_numpy.patch() before requests.post)") from None
