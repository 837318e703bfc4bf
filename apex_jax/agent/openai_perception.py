"""CAP and GD through an OpenAI-compatible chat-completions server (vLLM, SGLang, hosted Qwen-VL).

`OpenAIPerception` serves `describe` (the paper's CAP prompt) and `detect` (Qwen2.5-VL grounding)
of the `agent.perception.Perception` protocol by POSTing the frame as a PNG data URL to
{base_url}/chat/completions and parsing the JSON in the reply's text. `segment` is not a chat
model's job: pair this adapter with a segmentation backend.

Only the standard library and NumPy: HTTP through `urllib.request`, the PNG written with `zlib`
and `struct`, so a served model needs no extra dependency on the agent's side.

Faults: every reply that does not parse (not JSON, nested past the parser's depth, wrong types,
numbers beyond float range, NaN or inf, no choices) is a `PerceptionError` quoting at most
`_QUOTE_CHARS` characters of it. `close()` ends the calls in flight from another thread: the
socket of each (connecting, sending, waiting for or reading the reply) is shut down and a
backoff sleep is woken, so each call raises `PerceptionError` within moments; only a host-name
lookup in progress runs on to the system resolver's own timeout (an IP address in `base_url`,
as the default, needs none). Without `close()`, a call to a server that takes the request and
never answers lasts (retries + 1) * timeout_s + backoff_s * (2**retries - 1) seconds (91.5 s
at `OpenAIConfig`'s defaults; each attempt waits at most timeout_s to connect, timeout_s for
each piece of the reply and timeout_s for its body after the headers); with it, the runtime's
`stop()` (`agent.runtime`) leaves no worker behind.
"""

from __future__ import annotations

import base64
import dataclasses
import http.client
import json
import math
import os
import re
import socket
import struct
import threading
import time
import urllib.error
import urllib.request
import zlib
from collections.abc import Sequence
from typing import Any, TypeGuard

import numpy as np

from apex_jax.agent.perception import Box, Caption, Frame, Goal, PerceptionError

__all__ = ["OpenAIConfig", "OpenAIPerception"]

_QUOTE_CHARS = 200  # how much of an unparsable reply an error message quotes
_VALUE_CHARS = 40  # how much of one bad value an error message shows
_MAX_REPLY_BYTES = 8 << 20  # a chat completion is kilobytes; more is a server gone wrong
_CHUNK_BYTES = 1 << 16
_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.DOTALL | re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class OpenAIConfig:
    """Where and how to reach the served model.

    base_url: the API root, ending before /chat/completions ("http://127.0.0.1:8000/v1").
    model: the served model's name, sent as the request's "model".
    api_key_env: name of the environment variable holding the API key; the key is read at each
        call and sent as `Authorization: Bearer <key>` only when the variable is set and non-empty.
    timeout_s: seconds; the socket timeout of one attempt (connect, and each wait for data);
        the reply's body must also be complete within timeout_s of its headers (a server that
        trickles it is a timeout).
    retries: extra attempts after a connection error, timeout, HTTP 429 or 5xx (0: one attempt).
    backoff_s: seconds; the sleep after failed attempt k (0-based) is backoff_s * 2**k.
    max_tokens: the reply's token limit, sent as "max_tokens".
    temperature: sampling temperature in [0, 2], sent as "temperature" (0: greedy).
    """

    base_url: str = "http://127.0.0.1:8000/v1"
    model: str = "Qwen/Qwen2.5-VL-7B-Instruct"
    api_key_env: str = "OPENAI_API_KEY"
    timeout_s: float = 30.0
    retries: int = 2
    backoff_s: float = 0.5
    max_tokens: int = 512
    temperature: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.base_url, str) or not self.base_url.startswith(
            ("http://", "https://")
        ):
            raise ValueError(f"base_url must be an http(s) URL, got {self.base_url!r}")
        if not isinstance(self.model, str) or not self.model:
            raise ValueError(f"model must be a non-empty string, got {self.model!r}")
        if not isinstance(self.api_key_env, str) or not self.api_key_env:
            raise ValueError(f"api_key_env must be a non-empty string, got {self.api_key_env!r}")
        if not _is_number(self.timeout_s) or not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be a finite number > 0, got {self.timeout_s!r}")
        if not _is_int(self.retries) or self.retries < 0:
            raise ValueError(f"retries must be an int >= 0, got {self.retries!r}")
        if not _is_number(self.backoff_s) or self.backoff_s < 0:
            raise ValueError(f"backoff_s must be a finite number >= 0, got {self.backoff_s!r}")
        if not _is_int(self.max_tokens) or self.max_tokens < 1:
            raise ValueError(f"max_tokens must be an int >= 1, got {self.max_tokens!r}")
        if not _is_number(self.temperature) or not 0.0 <= self.temperature <= 2.0:
            raise ValueError(f"temperature must be a number in [0, 2], got {self.temperature!r}")


class OpenAIPerception:
    """CAP (`describe`) and GD (`detect`) answered by a vision-language model behind an
    OpenAI-compatible chat-completions API.

    Each call sends one user message: the frame's RGB as a PNG data URL, then the role's prompt;
    the reply's text (choices[0].message.content) must hold JSON, bare or in a ```json fence.
    Transport failures and replies that do not parse raise `PerceptionError`; nothing in a reply
    is dropped silently except GD boxes that lie wholly outside the image.

    `segment` is not served: a chat model returns no masks. Pair this adapter with a segmentation
    backend (e.g. `OraclePerception` in the simulator, or a Grounded-SAM server) for SEG.

    call_seconds: (role, wall seconds) of every `describe`/`detect` call in order, retries and
    backoff included, failed calls too, so the runtime can log model latency (it may clear it).

    `close()` (any thread) cuts the calls in flight short: each raises `PerceptionError` within
    moments (module docstring), and later calls raise at once until `prepare` opens the
    adapter again, as the runtime does at the start of each episode.
    """

    def __init__(self, config: OpenAIConfig) -> None:
        self.config = config
        self.url = config.base_url.rstrip("/") + "/chat/completions"
        self.call_seconds: list[tuple[str, float]] = []
        self._sockets = _Sockets()
        self._opener = urllib.request.build_opener(
            _HTTPHandler(self._sockets), _HTTPSHandler(self._sockets)
        )

    def prepare(self, mapping: Frame, grounding: Frame, goal: Goal) -> None:
        """Open the adapter again after `close()` (the runtime calls it before each episode;
        the frames and goal are not sent: a served model needs no compiling)."""
        self._sockets.closed.clear()

    def close(self) -> None:
        """End every call in flight (its socket is shut down, a backoff sleep woken); each
        raises `PerceptionError`, as does every later call until `prepare`."""
        self._sockets.close()

    def describe(self, frame: Frame, goal: Goal) -> list[Caption]:
        """CAP: the objects in view related to finding `goal.text`, in the model's order.

        Scores are clipped into [0.1, 1.0] (1.0: the goal itself); ref is None. Raises
        `PerceptionError` when the reply lacks "objects" or has a non-string or empty name or a
        non-numeric or non-finite score.
        """
        prompt = (
            f"You are guiding a drone that is searching for: {goal.text}.\n"
            "List the objects visible in this image that are related to finding it: the target "
            "itself, and objects or places it is likely to be on, in or near. Give each a "
            f"relevance score between 0.1 and 1.0, where 1.0 means the object is {goal.text} "
            "itself and 0.1 means barely related.\n"
            'Reply only with JSON: {"objects": [{"name": "<object>", "score": <number>}, ...]}. '
            'If nothing related is visible, reply {"objects": []}.'
        )
        text = self._chat("describe", frame, prompt)
        objects = _field(_parse_json(text), "objects", text)
        captions = []
        for item in objects:
            name = item.get("name") if isinstance(item, dict) else None
            if not isinstance(name, str) or not name.strip():
                raise PerceptionError(f"describe: object without a string name in {_quote(text)}")
            score = _finite(item.get("score"), "score", text)
            captions.append(Caption(name.strip(), float(np.clip(score, 0.1, 1.0))))
        return captions

    def segment(self, frame: Frame, captions: Sequence[Caption]) -> np.ndarray:
        """SEG is not served by a chat model: always raises `NotImplementedError`."""
        raise NotImplementedError(
            "OpenAIPerception serves describe and detect only; pair it with a segmentation "
            "backend (e.g. OraclePerception in the simulator, or a Grounded-SAM server) for segment"
        )

    def detect(self, frame: Frame, goal: Goal) -> list[Box]:
        """GD: boxes of `goal.text` in the frame, in the model's order.

        The model answers Qwen2.5-VL grounding boxes, bbox_2d = [x1, y1, x2, y2] in absolute
        pixels of the sent image (x: column, y: row, origin top-left). Each corner is rounded to
        the nearest int and both corners are read as inclusive pixels; swapped corners are
        reordered and the box is clipped to the image, giving `Box.bounds` = (row_min, col_min,
        row_max, col_max). A box with no pixel inside the image is dropped. confidence is
        clipped to [0, 1] (missing or null: 1.0) and is also the text_score; a missing label is
        `goal.text`. Raises `PerceptionError` when the reply lacks "boxes" or a box has no four
        finite numbers, a non-numeric confidence or a non-string label.

        Qwen2.5-VL answers in the pixels of the image its processor resized (sides rounded to
        multiples of 28 within its pixel budget); frames already of such a size are not rescaled.
        """
        height, width = frame.rgb.shape[:2]
        prompt = (
            f"Locate every {goal.text} in this image.\n"
            'Reply only with JSON: {"boxes": [{"bbox_2d": [x1, y1, x2, y2], "confidence": '
            '<number between 0 and 1>, "label": "<phrase>"}, ...]}, where x1, y1, x2, y2 are '
            f"absolute pixel coordinates in this {width}x{height} image (x: column, y: row, "
            'origin at the top-left corner). If there is none, reply {"boxes": []}.'
        )
        text = self._chat("detect", frame, prompt)
        boxes = []
        for item in _field(_parse_json(text), "boxes", text):
            corners = item.get("bbox_2d") if isinstance(item, dict) else None
            if not isinstance(corners, list) or len(corners) != 4:
                raise PerceptionError(f"detect: box without a 4-number bbox_2d in {_quote(text)}")
            x1, y1, x2, y2 = (round(_finite(value, "bbox_2d", text)) for value in corners)
            row_min, row_max = max(min(y1, y2), 0), min(max(y1, y2), height - 1)
            col_min, col_max = max(min(x1, x2), 0), min(max(x1, x2), width - 1)
            raw_confidence = item.get("confidence")
            confidence = (
                1.0 if raw_confidence is None else _finite(raw_confidence, "confidence", text)
            )
            confidence = float(np.clip(confidence, 0.0, 1.0))
            label = item.get("label", goal.text)
            if not isinstance(label, str):
                raise PerceptionError(f"detect: non-string label in {_quote(text)}")
            if row_min <= row_max and col_min <= col_max:
                bounds = (row_min, col_min, row_max, col_max)
                boxes.append(Box(bounds, confidence, confidence, label))
        return boxes

    def _chat(self, role: str, frame: Frame, prompt: str) -> str:
        """One chat completion with the frame and `prompt`; the reply's text."""
        image = base64.b64encode(_encode_png(frame.rgb)).decode("ascii")
        body = {
            "model": self.config.model,
            "messages": [
                {
                    "role": "user",
                    "content": [
                        {
                            "type": "image_url",
                            "image_url": {"url": f"data:image/png;base64,{image}"},
                        },
                        {"type": "text", "text": prompt},
                    ],
                }
            ],
            "temperature": self.config.temperature,
            "max_tokens": self.config.max_tokens,
        }
        start = time.perf_counter()
        try:
            raw = self._post(json.dumps(body).encode("utf-8"), role, start)
        finally:
            self.call_seconds.append((role, time.perf_counter() - start))
        reply = raw.decode("utf-8", "replace")
        try:
            content = json.loads(reply)["choices"][0]["message"]["content"]
        except (ValueError, LookupError, TypeError, RecursionError) as error:
            # RecursionError: a reply nested deeper than the parser goes (JSON has no depth cap).
            raise PerceptionError(f"{role}: not a chat completion: {_quote(reply)}") from error
        if not isinstance(content, str):
            raise PerceptionError(f"{role}: reply content is not text: {_quote(reply)}")
        return content

    def _post(self, data: bytes, role: str, start: float) -> bytes:
        """POST `data` as JSON with the retry policy of `OpenAIConfig`; the response body.
        `start`: when the call began (perf_counter), for the message of a call `close` cut."""
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.config.api_key_env)
        if key:
            headers["Authorization"] = f"Bearer {key}"
        attempts = self.config.retries + 1
        last_error = ""
        for attempt in range(attempts):
            request = urllib.request.Request(self.url, data=data, headers=headers, method="POST")
            try:
                return self._attempt(request)
            except urllib.error.HTTPError as error:
                last_error = f"HTTP {error.code}: {_quote(_error_body(error))}"
                # Other 4xx (bad request, auth, unknown model) will not change on a retry.
                if error.code != 429 and error.code < 500:
                    raise PerceptionError(
                        f"POST {self.url} failed after {attempt + 1} attempt(s): {last_error}"
                    ) from error
            except (OSError, http.client.HTTPException) as error:
                # OSError: refused or reset connections, URLError and socket timeouts.
                last_error = f"{type(error).__name__}: {error}"
            finally:
                self._sockets.release()
            if self._sockets.closed.is_set():
                break
            if attempt + 1 < attempts and self._sockets.closed.wait(
                self.config.backoff_s * 2**attempt
            ):
                break  # woken by close()
        if self._sockets.closed.is_set():
            raise PerceptionError(
                f"{role}: POST {self.url} cut short by close() after "
                f"{time.perf_counter() - start:.1f} s ({last_error or 'no reply yet'})"
            )
        raise PerceptionError(f"POST {self.url} failed after {attempts} attempt(s): {last_error}")

    def _attempt(self, request: urllib.request.Request) -> bytes:
        """One POST: the whole response body, at most `_MAX_REPLY_BYTES`, read within
        `timeout_s` of its headers."""
        if self._sockets.closed.is_set():
            raise ConnectionAbortedError("closed before the request")
        with self._opener.open(request, timeout=self.config.timeout_s) as response:
            deadline = time.perf_counter() + self.config.timeout_s
            body = bytearray()
            while chunk := response.read1(_CHUNK_BYTES):
                body += chunk
                if len(body) > _MAX_REPLY_BYTES:
                    raise http.client.HTTPException(f"reply longer than {_MAX_REPLY_BYTES} bytes")
                if time.perf_counter() > deadline:
                    raise TimeoutError(
                        f"reply still arriving {self.config.timeout_s} s after its headers"
                    )
        if self._sockets.closed.is_set():  # a shut-down socket can look like a short reply
            raise ConnectionAbortedError("closed while reading the reply")
        return bytes(body)


class _Sockets:
    """The sockets of the calls in flight, so that `close` can end them from another thread.

    Each connection's socket is registered as a duplicate descriptor before it connects: a
    shutdown through the duplicate ends a connect, a TLS handshake (which takes the original
    descriptor over) or a wait for data in the calling thread. `release` drops the calling
    thread's sockets after each attempt."""

    def __init__(self) -> None:
        self.closed = threading.Event()
        self._lock = threading.Lock()
        self._open: set[socket.socket] = set()
        self._mine = threading.local()

    def create_connection(
        self, address: tuple[str, int], timeout: float, source_address: Any = None
    ) -> socket.socket:
        """`socket.create_connection`'s job, with each socket registered before it connects
        (`http.client.HTTPConnection` calls this through its `_create_connection` hook)."""
        host, port = address
        error: OSError = OSError(f"getaddrinfo gave no address for {host}")
        for family, kind, proto, _, target in socket.getaddrinfo(host, port, 0, socket.SOCK_STREAM):
            sock = socket.socket(family, kind, proto)
            try:
                self._register(sock)
                sock.settimeout(timeout)
                if source_address:
                    sock.bind(source_address)
                sock.connect(target)
                return sock
            except OSError as failed:
                sock.close()
                error = failed
        raise error

    def _register(self, sock: socket.socket) -> None:
        duplicate = sock.dup()
        with self._lock:
            if self.closed.is_set():  # close() swept before this socket existed
                duplicate.close()
                raise ConnectionAbortedError("closed")
            self._open.add(duplicate)
        self._mine.__dict__.setdefault("sockets", []).append(duplicate)

    def release(self) -> None:
        """Close the duplicates of the calling thread's sockets (its attempt is over)."""
        mine = self._mine.__dict__.pop("sockets", [])
        with self._lock:
            for duplicate in mine:
                self._open.discard(duplicate)
                duplicate.close()

    def close(self) -> None:
        """Mark closed and shut down every registered socket (its owner's wait ends)."""
        self.closed.set()
        with self._lock:
            for duplicate in self._open:
                try:
                    duplicate.shutdown(socket.SHUT_RDWR)
                except OSError:  # not connected yet, or already gone: nothing to end
                    pass


def _tracked(connection: type[http.client.HTTPConnection], sockets: _Sockets):
    """A factory of `connection`s whose sockets `sockets` opens (urllib's `do_open` calls it
    as the connection class)."""

    def make(host: str, **kwargs: Any) -> http.client.HTTPConnection:
        made = connection(host, **kwargs)
        # http.client opens every socket through this hook (an attribute of each connection)
        made._create_connection = sockets.create_connection  # pyright: ignore[reportAttributeAccessIssue]
        return made

    return make


class _HTTPHandler(urllib.request.HTTPHandler):
    """urllib's http handler with `_Sockets`' connections."""

    def __init__(self, sockets: _Sockets) -> None:
        super().__init__()
        self._make = _tracked(http.client.HTTPConnection, sockets)

    def http_open(self, req: urllib.request.Request) -> http.client.HTTPResponse:
        return self.do_open(self._make, req)


class _HTTPSHandler(urllib.request.HTTPSHandler):
    """urllib's https handler with `_Sockets`' connections."""

    def __init__(self, sockets: _Sockets) -> None:
        super().__init__()
        self._make = _tracked(http.client.HTTPSConnection, sockets)

    def https_open(self, req: urllib.request.Request) -> http.client.HTTPResponse:
        return self.do_open(self._make, req)


def _error_body(error: urllib.error.HTTPError) -> str:
    """The body of an HTTP error reply ("" when reading it fails: the reply is gone)."""
    try:
        return error.read(_CHUNK_BYTES).decode("utf-8", "replace")
    except (OSError, http.client.HTTPException):
        return ""
    finally:
        error.close()


def _encode_png(rgb: np.ndarray) -> bytes:
    """u8[H, W, 3] -> the bytes of an 8-bit RGB PNG (filter type 0 on every row)."""
    image = np.asarray(rgb)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        raise ValueError(f"expected u8[H, W, 3] with H, W > 0, got {image.dtype}{image.shape}")
    height, width = image.shape[:2]
    rows = np.zeros((height, 1 + 3 * width), np.uint8)  # column 0: the per-row filter type (0)
    rows[:, 1:] = image.reshape(height, 3 * width)

    def chunk(kind: bytes, payload: bytes) -> bytes:
        crc = zlib.crc32(kind + payload) & 0xFFFFFFFF
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8 bits, truecolour
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(rows.tobytes(), 6))
        + chunk(b"IEND", b"")
    )


def _parse_json(text: str) -> dict[str, Any]:
    """The JSON object in a reply: the first fenced block's content if any, else the text."""
    fenced = _FENCE.search(text)
    try:
        payload = json.loads(fenced.group(1) if fenced else text)
    except (ValueError, RecursionError) as error:  # RecursionError: nested past the parser
        raise PerceptionError(f"reply is not JSON: {_quote(text)}") from error
    if not isinstance(payload, dict):
        raise PerceptionError(f"reply is not a JSON object: {_quote(text)}")
    return payload


def _field(payload: dict[str, Any], key: str, text: str) -> list[Any]:
    """payload[key], which must be a list; `text` is the reply, quoted on error."""
    value = payload.get(key)
    if not isinstance(value, list):
        raise PerceptionError(f'reply has no "{key}" list: {_quote(text)}')
    return value


def _finite(value: object, name: str, text: str) -> float:
    """`value` as a finite float; JSON booleans and strings are not numbers, nor are integers
    beyond float range."""
    number = _as_float(value)
    if number is None:
        shown = _shorten(repr(value), _VALUE_CHARS)
        raise PerceptionError(f"non-numeric or non-finite {name} {shown} in {_quote(text)}")
    return number


def _as_float(value: object) -> float | None:
    """A finite int or float (not a bool) as a float, else None."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except OverflowError:  # an int of hundreds of digits
        return None
    return number if math.isfinite(number) else None


def _is_number(value: object) -> TypeGuard[int | float]:
    """A finite int or float within float range, not a bool."""
    return _as_float(value) is not None


def _is_int(value: object) -> bool:
    """An int, not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


def _shorten(text: str, limit: int) -> str:
    """`text`, cut to `limit` characters and marked so when longer."""
    return text if len(text) <= limit else text[:limit] + "..."


def _quote(text: str) -> str:
    """A reply for an error message, truncated to `_QUOTE_CHARS` characters."""
    return repr(_shorten(text, _QUOTE_CHARS))
