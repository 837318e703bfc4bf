"""CAP and GD through an OpenAI-compatible chat-completions server (vLLM, SGLang, hosted Qwen-VL).

`OpenAIPerception` serves `describe` (the paper's CAP prompt) and `detect` (Qwen2.5-VL grounding)
of the `agent.perception.Perception` protocol by POSTing the frame as a PNG data URL to
{base_url}/chat/completions and parsing the JSON in the reply's text. `segment` is not a chat
model's job: pair this adapter with a segmentation backend.

Only the standard library and NumPy: HTTP through `urllib.request`, the PNG written with `zlib`
and `struct`, so a served model needs no extra dependency on the agent's side.
"""

from __future__ import annotations

import base64
import dataclasses
import http.client
import json
import math
import os
import re
import struct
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
_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.DOTALL | re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class OpenAIConfig:
    """Where and how to reach the served model.

    base_url: the API root, ending before /chat/completions ("http://127.0.0.1:8000/v1").
    model: the served model's name, sent as the request's "model".
    api_key_env: name of the environment variable holding the API key; the key is read at each
        call and sent as `Authorization: Bearer <key>` only when the variable is set and non-empty.
    timeout_s: seconds; the socket timeout of one attempt (connect, and each wait for data).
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
    """

    def __init__(self, config: OpenAIConfig) -> None:
        self.config = config
        self.url = config.base_url.rstrip("/") + "/chat/completions"
        self.call_seconds: list[tuple[str, float]] = []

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
            raw = self._post(json.dumps(body).encode("utf-8"))
        finally:
            self.call_seconds.append((role, time.perf_counter() - start))
        try:
            content = json.loads(raw)["choices"][0]["message"]["content"]
        except (ValueError, LookupError, TypeError) as error:
            reply = raw.decode("utf-8", "replace")
            raise PerceptionError(f"{role}: not a chat completion: {_quote(reply)}") from error
        if not isinstance(content, str):
            raise PerceptionError(f"{role}: reply content is not text: {_quote(repr(content))}")
        return content

    def _post(self, data: bytes) -> bytes:
        """POST `data` as JSON with the retry policy of `OpenAIConfig`; the response body."""
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.config.api_key_env)
        if key:
            headers["Authorization"] = f"Bearer {key}"
        attempts = self.config.retries + 1
        last_error = ""
        for attempt in range(attempts):
            request = urllib.request.Request(self.url, data=data, headers=headers, method="POST")
            try:
                with urllib.request.urlopen(request, timeout=self.config.timeout_s) as response:
                    return response.read()
            except urllib.error.HTTPError as error:
                detail = error.read().decode("utf-8", "replace")
                error.close()
                last_error = f"HTTP {error.code}: {_quote(detail)}"
                # Other 4xx (bad request, auth, unknown model) will not change on a retry.
                if error.code != 429 and error.code < 500:
                    raise PerceptionError(
                        f"POST {self.url} failed after {attempt + 1} attempt(s): {last_error}"
                    ) from error
            except (OSError, http.client.HTTPException) as error:
                # OSError: refused or reset connections, URLError and socket timeouts.
                last_error = f"{type(error).__name__}: {error}"
            if attempt + 1 < attempts:
                time.sleep(self.config.backoff_s * 2**attempt)
        raise PerceptionError(f"POST {self.url} failed after {attempts} attempt(s): {last_error}")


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
    except ValueError as error:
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
    """`value` as a finite float; JSON booleans and strings are not numbers."""
    if not _is_number(value):
        raise PerceptionError(f"non-numeric or non-finite {name} {value!r} in {_quote(text)}")
    return float(value)


def _is_number(value: object) -> TypeGuard[int | float]:
    """A finite int or float, not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_int(value: object) -> bool:
    """An int, not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


def _quote(text: str) -> str:
    """A reply for an error message, truncated to `_QUOTE_CHARS` characters."""
    return repr(text if len(text) <= _QUOTE_CHARS else text[:_QUOTE_CHARS] + "...")
