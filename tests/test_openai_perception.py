"""`agent.openai_perception` against a stub OpenAI-compatible server on 127.0.0.1: the request
(path, model, PNG data URL whose pixels round-trip, auth header), reply parsing of CAP and GD,
the retry policy (timeouts, 429/5xx, no retry on other 4xx) and the config's validation."""

from __future__ import annotations

import base64
import json
import socket
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np
import pytest

from apex_jax.agent.openai_perception import OpenAIConfig, OpenAIPerception
from apex_jax.agent.perception import Box, Caption, Frame, Goal, Perception, PerceptionError
from apex_jax.core.geometry import Camera

MODEL = "test/vl-model"
HEIGHT, WIDTH = 12, 20  # not square, so a transposed image or box shows
GOAL = Goal("red tent")
DATA_URL = "data:image/png;base64,"


def decode_png(data: bytes) -> np.ndarray:
    """The test's own reader of 8-bit RGB PNGs with filter type 0: u8[H, W, 3]."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    offset, idat, header = 8, b"", b""
    while offset < len(data):
        (length,) = struct.unpack(">I", data[offset : offset + 4])
        kind, payload = data[offset + 4 : offset + 8], data[offset + 8 : offset + 8 + length]
        (crc,) = struct.unpack(">I", data[offset + 8 + length : offset + 12 + length])
        assert crc == zlib.crc32(kind + payload) & 0xFFFFFFFF, kind
        header = payload if kind == b"IHDR" else header
        idat += payload if kind == b"IDAT" else b""
        offset += 12 + length
    width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", header)
    assert (depth, colour, interlace) == (8, 2, 0)
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, 1 + 3 * width)
    assert np.all(rows[:, 0] == 0)
    return rows[:, 1:].reshape(height, width, 3)


class Stub:
    """The server's script and what it saw. replies: (status, content) answered in turn, the
    last repeated; content is the assistant text for 200 (sent as is when `wrap` is off), the
    error body otherwise. delay_s: seconds each request waits first (cut short at teardown)."""

    def __init__(self) -> None:
        self.base_url = ""
        self.replies: list[tuple[int, str]] = [(200, '{"objects": []}')]
        self.wrap = True
        self.delay_s = 0.0
        self.hits = 0
        self.auth: list[str | None] = []
        self.bodies: list[dict] = []
        self.images: list[np.ndarray] = []
        self.lock = threading.Lock()
        self.released = threading.Event()

    def check(self, path: str, body: dict) -> str:
        """Why the request is wrong, or "" when it is a well-formed chat completion."""
        if path != "/v1/chat/completions":
            return f"wrong path {path}"
        if body.get("model") != MODEL:
            return f"wrong model {body.get('model')}"
        parts = body["messages"][0]["content"]
        urls = [part["image_url"]["url"] for part in parts if part["type"] == "image_url"]
        if len(urls) != 1 or not urls[0].startswith(DATA_URL):
            return f"no PNG data URL in {parts}"
        if not any(part["type"] == "text" and part["text"] for part in parts):
            return "no prompt"
        image = decode_png(base64.b64decode(urls[0][len(DATA_URL) :]))
        if image.shape != (HEIGHT, WIDTH, 3):
            return f"wrong image size {image.shape}"
        self.images.append(image)
        return ""


class Handler(BaseHTTPRequestHandler):
    """POST /v1/chat/completions: checks the request, then answers the stub's next reply (a
    malformed request gets 400 with the reason, which the client's error then quotes)."""

    server: StubServer

    def do_POST(self) -> None:
        stub = self.server.stub
        with stub.lock:
            reply = stub.replies[min(stub.hits, len(stub.replies) - 1)]
            stub.hits += 1
            stub.auth.append(self.headers.get("Authorization"))
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        stub.bodies.append(body)
        stub.released.wait(stub.delay_s)
        problem = stub.check(self.path, body)
        status, content = (400, problem) if problem else reply
        if status == 200 and stub.wrap:
            content = json.dumps(
                {"choices": [{"message": {"role": "assistant", "content": content}}]}
            )
        data = content.encode()
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except OSError:  # the client gave up (timeout) before the stub answered
            pass

    def log_message(self, format: str, *args: object) -> None:  # keep pytest's output clean
        pass


class StubServer(ThreadingHTTPServer):
    """The HTTP server; `stub` is the state its handler threads share."""

    stub: Stub


@pytest.fixture
def stub(monkeypatch: pytest.MonkeyPatch) -> Iterator[Stub]:
    """A running stub server; its URL is `stub.base_url`. Proxies from the environment would
    route 127.0.0.1 elsewhere, so they are bypassed."""
    monkeypatch.setenv("no_proxy", "*")
    server = StubServer(("127.0.0.1", 0), Handler)
    server.stub = Stub()
    server.stub.base_url = f"http://127.0.0.1:{server.server_address[1]}/v1"
    # A short poll interval: shutdown() waits for one, and every test starts its own server.
    thread = threading.Thread(target=server.serve_forever, args=(0.02,), daemon=True)
    thread.start()
    yield server.stub
    server.stub.released.set()
    server.shutdown()
    server.server_close()
    thread.join(timeout=5)


def client(stub: Stub, **overrides: Any) -> OpenAIPerception:
    """A client of the stub without backoff; `overrides` are `OpenAIConfig` fields."""
    options = {"base_url": stub.base_url, "model": MODEL, "timeout_s": 2.0, "backoff_s": 0.0}
    return OpenAIPerception(OpenAIConfig(**{**options, **overrides}))


@pytest.fixture
def frame() -> Frame:
    """A random u8[HEIGHT, WIDTH, 3] frame (only its RGB is sent)."""
    rgb = np.random.default_rng(0).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    depth = np.full((HEIGHT, WIDTH), 10.0, np.float32)
    camera = Camera(width=WIDTH, height=HEIGHT)
    return Frame(rgb, depth, np.zeros(3, np.float32), 0.0, camera)


OBJECTS = {
    "objects": [
        {"name": "red tent", "score": 1.3},
        {"name": "campfire", "score": 0.6},
        {"name": "trail", "score": 0.02},
        {"name": "backpack", "score": 1},
    ]
}
CAPTIONS = [
    Caption("red tent", 1.0),
    Caption("campfire", 0.6),
    Caption("trail", 0.1),
    Caption("backpack", 1.0),
]


def test_describe_sends_the_frame_and_clips_scores(stub: Stub, frame: Frame) -> None:
    stub.replies = [(200, json.dumps(OBJECTS))]
    perception = client(stub, max_tokens=77, temperature=0.3)
    assert isinstance(perception, Perception)
    assert perception.describe(frame, GOAL) == CAPTIONS
    np.testing.assert_array_equal(stub.images[0], frame.rgb)
    body = stub.bodies[0]
    assert (body["max_tokens"], body["temperature"]) == (77, 0.3)
    assert GOAL.text in body["messages"][0]["content"][1]["text"]
    assert [role for role, _ in perception.call_seconds] == ["describe"]
    assert perception.call_seconds[0][1] > 0


def test_describe_reads_a_fenced_block(stub: Stub, frame: Frame) -> None:
    stub.replies = [(200, f"Here is the list:\n```json\n{json.dumps(OBJECTS)}\n```\nDone.")]
    assert client(stub).describe(frame, GOAL) == CAPTIONS


def test_detect_converts_boxes_to_inclusive_row_col_bounds(stub: Stub, frame: Frame) -> None:
    boxes = [
        {"bbox_2d": [2, 3, 7, 9], "confidence": 0.8, "label": "red tent"},
        {"bbox_2d": [15.4, 10.2, 4.6, 1.8], "confidence": 1.5, "label": "tent"},  # swapped
        {"bbox_2d": [-4, -2, 30, 40], "label": "big"},  # clipped, no confidence
        {"bbox_2d": [25, 0, 30, 5], "confidence": 0.9, "label": "outside"},  # x beyond W: dropped
        {"bbox_2d": [0, -9, 5, -1], "confidence": -0.2},  # y above the image: dropped
        {"bbox_2d": [19, 11, 19, 11], "confidence": -0.2},  # one pixel, no label
    ]
    stub.replies = [(200, json.dumps({"boxes": boxes}))]
    perception = client(stub)
    assert perception.detect(frame, GOAL) == [
        Box((3, 2, 9, 7), 0.8, 0.8, "red tent"),
        Box((2, 5, 10, 15), 1.0, 1.0, "tent"),
        Box((0, 0, HEIGHT - 1, WIDTH - 1), 1.0, 1.0, "big"),
        Box((11, 19, 11, 19), 0.0, 0.0, GOAL.text),
    ]
    assert f"{WIDTH}x{HEIGHT}" in stub.bodies[0]["messages"][0]["content"][1]["text"]
    assert [role for role, _ in perception.call_seconds] == ["detect"]


def test_segment_is_not_served(stub: Stub, frame: Frame) -> None:
    with pytest.raises(NotImplementedError, match="segmentation backend"):
        client(stub).segment(frame, CAPTIONS)
    assert stub.hits == 0


@pytest.mark.parametrize(
    "role, content, reason",
    [
        ("describe", "I can see a red tent near a campfire.", "not JSON"),
        ("describe", '{"things": [{"name": "tent", "score": 0.5}]}', 'no "objects" list'),
        ("describe", '{"objects": [{"name": "tent", "score": "high"}]}', "non-numeric"),
        ("describe", '{"objects": [{"name": "tent", "score": NaN}]}', "non-finite score nan"),
        ("describe", '{"objects": [{"name": "tent"}]}', "score None"),
        ("describe", '{"objects": [{"name": 3, "score": 0.5}]}', "string name"),
        ("describe", '{"objects": [{"name": " ", "score": 0.5}]}', "string name"),
        ("describe", '["tent"]', "not a JSON object"),
        ("detect", '{"objects": []}', 'no "boxes" list'),
        ("detect", '{"boxes": [{"bbox_2d": [1, 2, 3], "label": "tent"}]}', "4-number bbox_2d"),
        ("detect", '{"boxes": [{"bbox_2d": [1, 2, 3, true]}]}', "bbox_2d True"),
        ("detect", '{"boxes": [{"bbox_2d": [1, 2, 3, 4], "confidence": "sure"}]}', "confidence"),
        ("detect", '{"boxes": [{"bbox_2d": [1, 2, 3, 4], "label": 7}]}', "non-string label"),
    ],
)
def test_malformed_replies_raise_quoting_the_reply(
    stub: Stub, frame: Frame, role: str, content: str, reason: str
) -> None:
    stub.replies = [(200, content)]
    with pytest.raises(PerceptionError, match=reason) as caught:
        getattr(client(stub), role)(frame, GOAL)
    assert repr(content) in str(caught.value)
    assert stub.hits == 1  # a bad reply is not a transport failure: no retry


def test_long_replies_are_quoted_truncated(stub: Stub, frame: Frame) -> None:
    stub.replies = [(200, "no JSON here " * 100)]
    with pytest.raises(PerceptionError) as caught:
        client(stub).describe(frame, GOAL)
    assert "no JSON here" in str(caught.value) and len(str(caught.value)) < 400


def test_a_reply_that_is_not_a_chat_completion_raises(stub: Stub, frame: Frame) -> None:
    stub.replies, stub.wrap = [(200, '{"error": "overloaded"}')], False
    with pytest.raises(PerceptionError, match="not a chat completion.*overloaded"):
        client(stub).describe(frame, GOAL)


def test_5xx_and_429_are_retried_with_exponential_backoff(
    stub: Stub, frame: Frame, monkeypatch: pytest.MonkeyPatch
) -> None:
    sleeps: list[float] = []
    perception = client(stub, retries=2, backoff_s=0.5)
    # the backoff is a wait on the adapter's closed event (close() wakes it): record, return
    monkeypatch.setattr(perception._sockets.closed, "wait", lambda s: sleeps.append(s) or False)
    stub.replies = [(500, "busy"), (429, "slow down"), (200, json.dumps(OBJECTS))]
    assert perception.describe(frame, GOAL) == CAPTIONS
    assert stub.hits == 3
    assert sleeps == [0.5, 1.0]


def test_persistent_5xx_raises_after_all_attempts(stub: Stub, frame: Frame) -> None:
    stub.replies = [(500, "internal error")]
    perception = client(stub, retries=2)
    with pytest.raises(PerceptionError) as caught:
        perception.detect(frame, GOAL)
    message = str(caught.value)
    assert stub.base_url in message and "3 attempt" in message and "500" in message
    assert "internal error" in message
    assert stub.hits == 3
    assert [role for role, _ in perception.call_seconds] == ["detect"]  # failures are timed too


def test_other_4xx_is_not_retried(stub: Stub, frame: Frame) -> None:
    stub.replies = [(400, "bad request")]
    with pytest.raises(PerceptionError, match="1 attempt.*HTTP 400.*bad request"):
        client(stub, retries=2).describe(frame, GOAL)
    assert stub.hits == 1


def test_timeouts_are_retried_then_raise(stub: Stub, frame: Frame) -> None:
    stub.delay_s = 3.0
    start = time.perf_counter()
    with pytest.raises(PerceptionError, match="2 attempt.*timed out"):
        client(stub, timeout_s=0.2, retries=1).describe(frame, GOAL)
    assert time.perf_counter() - start < 1.5
    assert stub.hits == 2


def test_connection_errors_are_retried_then_raise(
    frame: Frame, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("no_proxy", "*")
    with socket.socket() as probe:  # a port that was free a moment ago: nobody listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url = f"http://127.0.0.1:{port}/v1"
    config = OpenAIConfig(base_url=url, model=MODEL, retries=1, backoff_s=0.0)
    with pytest.raises(PerceptionError, match=f"{url}/chat/completions.*2 attempt"):
        OpenAIPerception(config).describe(frame, GOAL)


def test_authorization_only_when_the_key_is_set(
    stub: Stub, frame: Frame, monkeypatch: pytest.MonkeyPatch
) -> None:
    perception = client(stub, api_key_env="APEX_TEST_API_KEY")
    monkeypatch.delenv("APEX_TEST_API_KEY", raising=False)
    perception.describe(frame, GOAL)
    monkeypatch.setenv("APEX_TEST_API_KEY", "sk-test-123")
    perception.describe(frame, GOAL)
    assert stub.auth == [None, "Bearer sk-test-123"]


def test_config_defaults() -> None:
    config = OpenAIConfig()
    assert (config.base_url, config.model) == (
        "http://127.0.0.1:8000/v1",
        "Qwen/Qwen2.5-VL-7B-Instruct",
    )
    assert (config.api_key_env, config.timeout_s, config.retries) == ("OPENAI_API_KEY", 30.0, 2)
    assert (config.backoff_s, config.max_tokens, config.temperature) == (0.5, 512, 0.0)


@pytest.mark.parametrize(
    "field, value",
    [
        ("base_url", "127.0.0.1:8000/v1"),
        ("model", ""),
        ("api_key_env", ""),
        ("timeout_s", 0.0),
        ("timeout_s", float("inf")),
        ("retries", -1),
        ("retries", 1.5),
        ("retries", True),
        ("backoff_s", -0.1),
        ("backoff_s", float("nan")),
        ("max_tokens", 0),
        ("temperature", -0.5),
        ("temperature", 2.5),
    ],
)
def test_config_validation_names_the_field(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        OpenAIConfig(**{field: value})
