"""The perception protocol of the APEX agent: the three model roles of the paper, typed.

APEX's mapping and grounding modules call three models (paper sec. 3.3 and 3.5):

    describe  CAP: (image, goal text) -> the objects in view with relevance scores in [0.1, 1]
              (the paper's VLM, Qwen2.5-VL, prompted for JSON).
    segment   SEG: (image, captions) -> one mask per caption (Grounded-SAM).
    detect    GD:  (image, goal text) -> boxes with confidences (GroundingDINO).

`Perception` is that interface; the runtime (`agent.runtime`) calls nothing else, so any model
behind it flies the same agent. `OraclePerception` answers from the simulator's label and
instance images with the simulator's own error models (`sim.perception.captions.perceive`
for describe + segment, `sim.perception.detector.detect` for detect) and a configurable latency
per call; the
OpenAI-compatible client for served models is `agent.openai_perception`.

Image conventions: `Frame.rgb` u8[H, W, 3]; masks bool[K, H, W]; a `Box` is inclusive pixel
bounds (row_min, col_min, row_max, col_max) like `detector.Detection.box`.
"""

from __future__ import annotations

import dataclasses
import re
import threading
from collections.abc import Callable, Sequence
from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from apex_jax.core.checks import check_fields
from apex_jax.core.geometry import Camera, body_to_world_rotation, make_pose, pixel_rays
from apex_jax.sim.perception.captions import DEFAULT_PERCEPTION, PerceptionParams, perceive
from apex_jax.sim.perception.detector import DEFAULT_DETECTOR, DetectorParams, detect
from apex_jax.sim.scenes import CLASSES, COLOURS

__all__ = [
    "Box",
    "Caption",
    "Combined",
    "Frame",
    "Goal",
    "Latency",
    "OraclePerception",
    "Perception",
    "PerceptionError",
    "box_point",
]


class PerceptionError(RuntimeError):
    """A model call that failed: an unreachable server, a timeout, or a reply that does not
    parse. The runtime logs it and carries on with the maps it has."""


class Goal(NamedTuple):
    """What to find. text: the description ("a red tent"). class_id, colour_id: the simulator's
    ids of the same description (`sim.scenes`), read only by `OraclePerception` (0: unknown)."""

    text: str
    class_id: int = 0
    colour_id: int = 0


class Frame(NamedTuple):
    """One observation of the UAV's level camera.

    rgb: u8[H, W, 3]. depth: f32[H, W] planar metres (`camera.max_depth`: no return).
    position: f32[3] scene frame, metres; yaw: radians. camera: the intrinsics of both images.
    index: the world's frame counter. labels, instances: u8[H, W] class ids and instance values
    (the simulator's ground truth; None from a real camera), read only by `OraclePerception`.
    """

    rgb: np.ndarray
    depth: np.ndarray
    position: np.ndarray
    yaw: float
    camera: Camera
    index: int = 0
    labels: np.ndarray | None = None
    instances: np.ndarray | None = None


class Caption(NamedTuple):
    """One object CAP lists: its text ("blue tent") and relevance score in [0.1, 1.0]. ref: a
    backend's own handle on the object (the oracle's mask index), None elsewhere."""

    text: str
    score: float
    ref: int | None = None


class Box(NamedTuple):
    """One GD box: inclusive pixel bounds (row_min, col_min, row_max, col_max), the box
    confidence and text score in [0, 1], and its phrase. point: the object's 3D position
    (scene frame, m) when the backend knows it (the oracle: `detector.detect`'s RP point, the
    mean of the object's own pixels); None: the runtime back-projects the box (`box_point`)."""

    bounds: tuple[int, int, int, int]
    confidence: float
    text_score: float
    label: str = ""
    point: tuple[float, float, float] | None = None


@runtime_checkable
class Perception(Protocol):
    """The three roles. Each may block (a served model takes seconds) and may raise
    `PerceptionError`; none may return non-finite scores."""

    def describe(self, frame: Frame, goal: Goal) -> list[Caption]: ...

    def segment(self, frame: Frame, captions: Sequence[Caption]) -> np.ndarray: ...

    def detect(self, frame: Frame, goal: Goal) -> list[Box]: ...


def _mentions(text: str, name: str) -> bool:
    return re.search(rf"\b{re.escape(name)}\b", text) is not None


class Combined:
    """A `Perception` whose roles come from different backends: e.g. a served VLM's describe
    and detect (`agent.openai_perception.OpenAIPerception`) with a segmenter's segment.
    `close` and `prepare` reach every backend that has them."""

    def __init__(self, describe: Perception, segment: Perception, detect: Perception):
        self.roles = {"describe": describe, "segment": segment, "detect": detect}

    def describe(self, frame: Frame, goal: Goal) -> list[Caption]:
        return self.roles["describe"].describe(frame, goal)

    def segment(self, frame: Frame, captions: Sequence[Caption]) -> np.ndarray:
        return self.roles["segment"].segment(frame, captions)

    def detect(self, frame: Frame, goal: Goal) -> list[Box]:
        return self.roles["detect"].detect(frame, goal)

    def _each(self, method: str, *args) -> None:
        for backend in {id(b): b for b in self.roles.values()}.values():
            call = getattr(backend, method, None)
            if callable(call):
                call(*args)

    def prepare(self, mapping: Frame, grounding: Frame, goal: Goal) -> None:
        self._each("prepare", mapping, grounding, goal)

    def close(self) -> None:
        self._each("close")


def box_point(frame: Frame, bounds: tuple[int, int, int, int]) -> np.ndarray | None:
    """RP for a box without a known point (paper sec. 3.5): the mean of the back-projected
    valid depth pixels inside `bounds` whose depth lies within 10 % of the box's median depth
    (the object, not the background around it). f32[3] scene frame, metres; None when the box
    holds no valid depth."""
    r0, c0, r1, c1 = (int(v) for v in bounds)
    depth = np.asarray(frame.depth, np.float32)[r0 : r1 + 1, c0 : c1 + 1]
    valid = np.isfinite(depth) & (depth > 0) & (depth < frame.camera.max_depth)
    if not valid.any():
        return None
    near = valid & (np.abs(depth - np.median(depth[valid])) <= 0.1 * np.median(depth[valid]))
    rows, cols = np.nonzero(near)
    rays = np.asarray(pixel_rays(frame.camera))[rows + r0, cols + c0]  # body frame, forward = 1
    points = rays * depth[rows, cols][:, None]
    rotation = np.asarray(body_to_world_rotation(make_pose(frame.position, frame.yaw)))
    world = points @ rotation.T + np.asarray(frame.position, np.float32)
    return world.mean(axis=0).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Latency:
    """Seconds each oracle call takes (it sleeps that long before answering), in the order of
    the paper's models: describe 2.0 (a VLM call of a few seconds, the bottleneck the
    asynchronous framework hides), segment 0.3 (Grounded-SAM), detect 0.2 (GroundingDINO).
    `Latency.zero()`: instant answers."""

    describe_s: float = 2.0
    segment_s: float = 0.3
    detect_s: float = 0.2

    def __post_init__(self):
        check_fields(self, ("describe_s", "segment_s", "detect_s"))

    @classmethod
    def zero(cls) -> Latency:
        return cls(0.0, 0.0, 0.0)


class OraclePerception:
    """`Perception` from the simulator's ground truth: describe + segment are
    `sim.perception.captions.perceive` (the simulated CAP + SEG), detect is
    `sim.perception.detector.detect` (the simulated GD + RP), each on the frame's label,
    instance and depth images, after sleeping its `Latency`.

    colour_table: u8[C, 256] of the scene (`sim.tasks.Dataset.colour_tables[scene]`).
    num_masks: K captions per frame (`EnvConfig.num_masks`). perception, detector: the error
    models (`PerceptionParams`, `DetectorParams`). seed: None for the noise-free models;
    otherwise per-frame effects are drawn from (seed, frame.index) and the persistent ones from
    the seed (one episode). sleep: how a call waits out its latency (default: a wait that
    `close` interrupts).
    """

    def __init__(
        self,
        colour_table: np.ndarray,
        num_masks: int = 8,
        perception: PerceptionParams = DEFAULT_PERCEPTION,
        detector: DetectorParams = DEFAULT_DETECTOR,
        latency: Latency = Latency(),
        seed: int | None = None,
        sleep: Callable[[float], object] | None = None,
    ):
        self.colour_table = np.asarray(colour_table)
        self.num_masks = int(num_masks)
        self.perception = perception
        self.detector = detector
        self.latency = latency
        self.seed = seed
        self._closed = threading.Event()
        self._sleep = sleep or self._closed.wait
        self._masks: tuple[int, np.ndarray] | None = None  # (frame index, masks) of describe

    def _keys(self, frame: Frame, role: int):
        if self.seed is None:
            return None, None
        root = jax.random.PRNGKey(self.seed)
        return jax.random.fold_in(jax.random.fold_in(root, role), frame.index), root

    @staticmethod
    def _truth(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        if frame.labels is None or frame.instances is None:
            raise PerceptionError("OraclePerception needs the simulator's labels and instances")
        return frame.labels, frame.instances

    def perceive(self, frame: Frame, goal: Goal) -> tuple[np.ndarray, np.ndarray]:
        """(masks bool[K, H, W], scores f32[K]) of `sim.perception.captions.perceive` on
        `frame`, without the latency: what describe + segment return together."""
        labels, instances = self._truth(frame)
        key, identity = self._keys(frame, 1)
        masks, scores = perceive(
            labels,
            instances,
            frame.depth,
            self.colour_table,
            goal.class_id,
            goal.colour_id,
            key,
            self.num_masks,
            self.perception,
            identity_key=identity,
        )
        return np.asarray(masks), np.asarray(scores)

    def prepare(self, mapping: Frame, grounding: Frame, goal: Goal) -> None:
        """Compile the simulated CAP + SEG on a mapping frame and GD on a grounding frame (no
        latency, nothing kept), and reopen a closed backend."""
        self._closed.clear()
        self.perceive(mapping, goal)
        self._sleep, sleep = (lambda seconds: None), self._sleep
        try:
            self.detect(grounding, goal)
        finally:
            self._sleep = sleep

    def close(self) -> None:
        """Wake a call waiting out its latency (the runtime is stopping); later calls answer at
        once until `prepare` opens the backend again."""
        self._closed.set()

    def describe(self, frame: Frame, goal: Goal) -> list[Caption]:
        """The K captions (padding included: score 0.1, empty mask) with `ref` = mask index,
        texts "colour class" of the mask's pixels."""
        self._sleep(self.latency.describe_s)
        masks, scores = self.perceive(frame, goal)
        self._masks = (frame.index, masks)
        labels, instances = self._truth(frame)
        captions = []
        for k, (mask, score) in enumerate(zip(masks, scores, strict=True)):
            text = ""
            if mask.any():
                row, col = np.argwhere(mask)[0]
                cls, inst = int(labels[row, col]), int(instances[row, col])
                colour = COLOURS[int(self.colour_table[cls, inst])]
                text = f"{colour} {CLASSES[cls]}" if colour != "none" else CLASSES[cls]
            captions.append(Caption(text, float(score), k))
        return captions

    def segment(self, frame: Frame, captions: Sequence[Caption]) -> np.ndarray:
        """bool[len(captions), H, W]: for a caption of this backend's describe (`ref` set), the
        mask it made for this frame; for another model's caption (ref None, e.g. a served
        VLM's "red tent"), the exact pixels of every object whose class name the text contains
        and whose colour it names (any colour when it names none): SEG as an oracle."""
        self._sleep(self.latency.segment_s)
        labels, instances = self._truth(frame)
        cached = self._masks[1] if self._masks and self._masks[0] == frame.index else None
        masks = np.zeros((len(captions), *labels.shape), bool)
        colours = self.colour_table[labels, instances]
        for i, caption in enumerate(captions):
            if caption.ref is not None:
                if cached is None:
                    raise PerceptionError("OraclePerception.segment: describe another frame?")
                masks[i] = cached[caption.ref]
                continue
            text = caption.text.lower()
            named = [c for c, name in enumerate(COLOURS) if c and _mentions(text, name)]
            for cls, name in enumerate(CLASSES):
                if cls and _mentions(text, name):
                    here = labels == cls
                    masks[i] |= here & np.isin(colours, named) if named else here
        return masks

    def detect(self, frame: Frame, goal: Goal) -> list[Box]:
        """The accepted box of `sim.perception.detector.detect` (none or one), its RP point
        included."""
        self._sleep(self.latency.detect_s)
        labels, instances = self._truth(frame)
        key, identity = self._keys(frame, 2)
        found = detect(
            jnp.asarray(labels),
            jnp.asarray(instances),
            jnp.asarray(frame.depth, jnp.float32),
            jnp.asarray(self.colour_table),
            goal.class_id,
            goal.colour_id,
            make_pose(frame.position, frame.yaw),
            frame.camera,
            key,
            self.detector,
            identity_key=identity,
        )
        if not bool(found.found):
            return []
        bounds = tuple(int(v) for v in np.asarray(found.box))
        point = tuple(float(v) for v in np.asarray(found.point))
        return [
            Box(
                bounds,  # pyright: ignore[reportArgumentType]  # four ints
                float(found.confidence),
                float(found.text_score),
                CLASSES[int(found.class_id)],
                point,  # pyright: ignore[reportArgumentType]  # three floats
            )
        ]
