"""Videos of episodes: what the UAV saw, where it flew and its three maps growing, decision by
decision.

Each video frame is one decision's picture, composed in NumPy (text by Pillow) from one `Shot`:

    caption: method, task and description; the decision; the outcome once the episode is over
    [camera | scene from above | attraction map | exploration map | obstacle map]

the panels `panel` pixels high: the camera frame (RGB of the rendered labels and object
colours, `sim.picture.frame_rgb`), then `sim.picture.StatePainter.paint`'s four panels with the
path flown so far on the scene panel (magenta), the goal (gold) and, on the last frame, the
flight to a declared estimate and the estimate (cyan). An episode of n decisions gives n + 1
shots: its first frame, then the frame after each decision; the last shot is held for `hold`
more frames, so that the outcome can be read.

Where the shots come from:

* `reflight`: eval.py's episodes of a method flown again, decision by decision, with the keys
  and batch of the evaluation (`evaluation.task_batches`, `evaluation.step_episodes`): the same
  episodes, which it returns so that the caller can check them against the scored ones. Its
  camera panel is the frame the grounding module reads (the env's exposed frame).
* `ShotRecorder`: the agent runtime's `on_decision` hook (`agent.runtime.Runtime`): the
  mapping frame and the maps the policy read at each decision (in async mode, the newest
  published attraction and exploration maps with the action module's obstacle map).

`write_video` encodes the frames through imageio: an H.264 MP4 with the ffmpeg binary of
imageio-ffmpeg, or, where that is not installed, a GIF through Pillow (whose last frame of an
episode lasts `1 + hold` frame times instead of being repeated: Pillow merges repeated frames).
"""

from __future__ import annotations

import functools
import importlib.util
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from apex_jax.agent.perception import Frame
from apex_jax.core.maps import MapState
from apex_jax.experiments import evaluation
from apex_jax.sim.env import AerialObjectNav, NavState
from apex_jax.sim.picture import MapViews, StatePainter, frame_rgb, map_views, resize

__all__ = [
    "FPS",
    "PANEL",
    "Flight",
    "Shot",
    "ShotRecorder",
    "compose",
    "has_ffmpeg",
    "outcome_text",
    "reflight",
    "video_frames",
    "write_video",
]

FPS = 5
"""Video frames (decisions) per second."""
PANEL = 160
"""Pixels of each panel's side (height)."""

_TITLES = ("camera", "scene from above", "attraction map", "exploration map", "obstacle map")
_LEGEND = "gold: goal   magenta: path   cyan: estimate"
_GAP = 4  # white pixels between the camera and the painter's panels
_BLOCK = 16  # the encoder's macro block: frame sides are padded to a multiple of it
_INK = (20, 20, 20)


class Shot(NamedTuple):
    """One decision's picture data. camera: u8[h, w, 3], the UAV's frame (scaled to the panels'
    height when composed).
    position: f32[3] where the frame was taken (scene frame, m); yaw: heading (rad).
    views: the maps seen from above (`sim.picture.MapViews`)."""

    camera: np.ndarray
    position: np.ndarray
    yaw: float
    views: MapViews


class Flight(NamedTuple):
    """One episode of a video. title: its first caption line (method, task, description).
    task: the task index in the env's split. shots: n + 1 for n decisions. end: f32[3], where the
    UAV ended (after any flight to the estimate). estimate: f32[3], the declared target, None if
    none was. outcome: the last frames' verdict (`outcome_text`)."""

    title: str
    task: int
    shots: list[Shot]
    end: np.ndarray
    estimate: np.ndarray | None
    outcome: str


def outcome_text(row: dict) -> str:
    """The verdict of an episode from its eval.py row (`evaluation.episode_rows`): success or
    the failure's cause, with the estimate's distance to the goal."""
    if row["success"]:
        return f"success: estimate {row['ne_m']:.1f} m from the goal"
    if row["collided"]:
        return "failure: collision"
    if row["out_of_bounds"]:
        return "failure: left the map"
    if row["detected"]:
        return f"failure: estimate {row['ne_m']:.0f} m from the goal"
    return f"failure: no estimate in {row['steps']} decisions"


def _camera_panel(rgb: np.ndarray, panel: int) -> np.ndarray:
    return resize(np.asarray(rgb), panel, round(panel * rgb.shape[1] / rgb.shape[0]))


class ShotRecorder:
    """Shots of an agent runtime flight: pass `add` as `Runtime`'s on_decision (it is called
    from the action decision module's thread; each call copies the maps to the host). panel:
    the camera panel's side in pixels."""

    def __init__(self, panel: int = PANEL):
        self.panel = int(panel)
        self.shots: list[Shot] = []

    def add(self, frame: Frame, map_state: MapState) -> None:
        """Keep the shot of `frame` (its RGB, pose) and `map_state` (map frame)."""
        self.shots.append(
            Shot(
                _camera_panel(frame.rgb, self.panel),
                np.asarray(frame.position, np.float32),
                float(frame.yaw),
                map_views(map_state),
            )
        )


def reflight(
    env: AerialObjectNav,
    act: evaluation.Act,
    tasks,
    key: jax.Array,
    config: evaluation.EvalConfig,
    count: int,
    batch_size: int | None = None,
    method: str = "",
    panel: int = PANEL,
) -> tuple[list[Flight], evaluation.Rollout]:
    """The first `count` episodes of `evaluation.evaluate(env, act, tasks, key, config,
    batch_size)` flown again decision by decision and recorded (its whole first batch is flown
    again: the evaluation drew the keys, and compiled the arithmetic, for that batch). Returns
    (their `Flight`s, titled by `method`; the rollout of that first batch's tasks as host NumPy,
    to compare with the evaluation's)."""
    chunk, padded, chunk_key = next(evaluation.task_batches(tasks, key, batch_size))
    count = min(int(count), len(chunk))
    colours = np.asarray(env.arrays.colours)
    scene_of = np.asarray(env.arrays.tasks.scene)
    shots: list[list[Shot]] = [[] for _ in range(count)]
    running = np.ones(count, bool)  # the episodes that take the coming decision
    record = None
    episodes = evaluation.step_episodes(env, act, jnp.asarray(padded), chunk_key, config)
    for state, record, active in episodes:
        host = jax.tree.map(
            lambda x: np.asarray(x[:count]),
            (state.pipeline_state, state.info["labels"], state.info["instances"], state.done),
        )
        nav, labels, instances, done = host
        end = np.asarray(record.position[:count])
        for b in np.flatnonzero(running):
            if done[b] > 0:  # the move ended the episode and the env reset: keep its last views
                shots[b].append(shots[b][-1]._replace(position=end[b]))
                continue
            one: NavState = jax.tree.map(lambda x, b=b: x[b], nav)
            rgb = frame_rgb(labels[b], instances[b], colours[scene_of[chunk[b]]])
            shots[b].append(
                Shot(
                    _camera_panel(rgb, panel),
                    np.asarray(one.position),
                    float(one.yaw),
                    map_views(one.maps),
                )
            )
        running = np.asarray(active[:count])
    assert record is not None  # step_episodes yields at least the first frame
    rollout = jax.tree.map(lambda x: np.asarray(x)[: len(chunk)], record)
    scored = evaluation.to_record(env, chunk, rollout, 0.0)
    seen = np.asarray(env.arrays.tasks.seen)[chunk]
    rows = evaluation.episode_rows(method, 0, chunk, scored, rollout, seen)
    flights = [
        Flight(
            f"{method}, task {chunk[b]}: {env.descriptions[chunk[b]]}",
            int(chunk[b]),
            shots[b],
            rollout.position[b],
            rollout.point[b] if rollout.detected[b] else None,
            outcome_text(rows[b]),
        )
        for b in range(count)
    ]
    return flights, rollout


@functools.cache
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def compose(painter: StatePainter, flight: Flight, index: int) -> np.ndarray:
    """u8[H, W, 3]: video frame `index` (0 to len(flight.shots) - 1) of `flight`: the caption,
    the panel titles and the panels of the module docstring, painted by `painter` (whose height
    sets the panels'); sides padded with white to multiples of 16 pixels."""
    shot, last = flight.shots[index], index == len(flight.shots) - 1
    path = np.array([s.position for s in flight.shots[: index + 1]])
    position = shot.position
    if last:
        path, position = np.concatenate([path, flight.end[None]]), flight.end
    scene = painter.paint(
        flight.task,
        flight.shots[0].position,
        position,
        shot.yaw,
        shot.views,
        path,
        flight.estimate if last else None,
    )
    size = max(painter.height // 13, 9)
    line = size + 5
    top = 2 * line + 4  # two caption lines, then the titles
    camera = _camera_panel(shot.camera, painter.height)
    panels = np.concatenate(
        [camera, np.full((painter.height, _GAP, 3), 255, np.uint8), scene], axis=1
    )
    height = -(-(top + line + panels.shape[0]) // _BLOCK) * _BLOCK
    width = -(-panels.shape[1] // _BLOCK) * _BLOCK
    canvas = np.full((height, width, 3), 255, np.uint8)
    canvas[top + line : top + line + panels.shape[0], : panels.shape[1]] = panels
    image = Image.fromarray(canvas)
    draw = ImageDraw.Draw(image)
    font = _font(size)
    steps = len(flight.shots) - 1
    status = f"decision {index} of {steps}" + (f"   {flight.outcome}" if last else "")
    draw.text((4, 2), flight.title, fill=_INK, font=font)
    draw.text((4, 2 + line), status, fill=_INK, font=font)
    draw.text((width - 4, 2 + line), _LEGEND, fill=_INK, font=font, anchor="ra")
    grid = painter.env.config.grid
    step = round(painter.height * grid.shape[0] / grid.shape[1]) + _GAP  # a map panel and gap
    maps_left = camera.shape[1] + _GAP + scene.shape[1] - 3 * step + _GAP
    lefts = [0, camera.shape[1] + _GAP, *(maps_left + i * step for i in range(3))]
    for left, title in zip(lefts, _TITLES, strict=True):
        draw.text((left + 2, top), title, fill=_INK, font=font)
    return np.asarray(image)


def video_frames(
    painter: StatePainter, flights: Iterable[Flight], hold: int
) -> Iterator[tuple[np.ndarray, int]]:
    """(frame, how many frame times it lasts) of every shot of `flights` in order: 1, and
    1 + hold for each flight's last shot."""
    for flight in flights:
        for index in range(len(flight.shots)):
            yield compose(painter, flight, index), 1 + hold * (index == len(flight.shots) - 1)


def has_ffmpeg() -> bool:
    """Whether imageio can write MP4: its ffmpeg plugin's package (imageio-ffmpeg) and binary
    are installed."""
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        return False
    import imageio_ffmpeg

    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # the package without a binary for this platform
        return False
    return True


def write_video(
    path: Path,
    flights: Iterable[Flight],
    painter: StatePainter,
    fps: float = FPS,
    hold: int | None = None,
) -> Path:
    """Encode the frames of `flights` (`compose`, panels of painter.height pixels) at `fps`
    frames a second, each episode's last frame held `hold` more frames (None: fps, one
    second): an MP4 at `path` with the suffix .mp4, or where imageio's ffmpeg plugin is missing
    (`has_ffmpeg`) a GIF with the suffix .gif. Returns the path written: an MP4 holds
    sum(steps + 1 + hold) frames, a GIF sum(steps + 1)."""
    import imageio.v2 as imageio
    import imageio.v3 as iio

    hold = round(fps) if hold is None else int(hold)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = video_frames(painter, flights, hold)
    if has_ffmpeg():
        path = path.with_suffix(".mp4")
        writer = imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264")
        try:
            for frame, repeat in frames:
                for _ in range(repeat):
                    writer.append_data(frame)
        finally:
            writer.close()
        return path
    path = path.with_suffix(".gif")
    pictures, times = zip(*frames, strict=True)
    durations = [1000.0 * repeat / fps for repeat in times]
    iio.imwrite(path, list(pictures), plugin="pillow", duration=durations, loop=0)
    return path
