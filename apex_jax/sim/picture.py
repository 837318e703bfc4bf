"""Pictures of the simulator for people, rasterised in NumPy alone (no matplotlib on this path,
so they are fast and need no display).

`class_colors` and `top_down` colour a scene from above by class (`experiments.viz` draws its
figures with them). `StatePainter` draws one environment's state as a uint8 RGB picture, the
gymnasium adapters' `render_mode="rgb_array"`; four panels of `height` pixels, left to right:

* the scene from above (north up), with the episode's map region (dashed black rectangle), the
  goal instance (gold disc) and its success radius (gold ring), and the UAV (red triangle
  pointing along its heading);
* the attraction map, max over height (black 0 to pale yellow 1, magma-like);
* the exploration map, max over height, scaled by its largest value (purple 0 to yellow,
  viridis-like);
* the obstacle map as the height of the highest occupied voxel of each column (white: none
  known, light to dark grey: low to high); the three maps carry the UAV's marker too.

`StatePainter.paint` draws the same panels from a pose and the maps' `MapViews` (their
top-down projections, `map_views`), optionally with the path flown so far (a magenta line) and a
declared target estimate (a cyan disc) on the scene panel: the frames of the evaluation videos
(`experiments.video`).

`Window` shows pictures in a matplotlib window (`render_mode="human"`), where
`display_available` says one can open.
"""

from __future__ import annotations

import os
import sys
from typing import NamedTuple

import numpy as np

from apex_jax.core.maps import MapState
from apex_jax.sim import scenes
from apex_jax.sim.env import AerialObjectNav, NavState

__all__ = [
    "PANEL_HEIGHT",
    "MapViews",
    "StatePainter",
    "Window",
    "class_colors",
    "display_available",
    "frame_rgb",
    "map_views",
    "resize",
    "top_down",
]

PANEL_HEIGHT = 256
"""Pixels of each panel of a `StatePainter` picture, top to bottom."""

_PALETTE = {
    "air": (1, 1, 1),
    "grass": (0.55, 0.78, 0.45),
    "road": (0.35, 0.35, 0.38),
    "sidewalk": (0.7, 0.7, 0.7),
    "sand": (0.93, 0.85, 0.6),
    "water": (0.35, 0.6, 0.9),
    "plaza": (0.8, 0.75, 0.7),
    "dirt": (0.6, 0.48, 0.33),
    "driveway": (0.5, 0.5, 0.5),
    "building": (0.55, 0.45, 0.5),
    "house": (0.8, 0.5, 0.4),
    "roof": (0.65, 0.3, 0.25),
    "fence": (0.45, 0.35, 0.25),
    "pier": (0.5, 0.4, 0.3),
    "tree": (0.15, 0.45, 0.15),
}

# Matplotlib's "tab20" table (8-bit), written out so that the colours need no matplotlib.
_OBJECT_COLORS = (
    (31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44),
    (152, 223, 138), (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213),
    (140, 86, 75), (196, 156, 148), (227, 119, 194), (247, 182, 210), (127, 127, 127),
    (199, 199, 199), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229),
)  # fmt: skip

# Five stops of matplotlib's magma and viridis, linearly interpolated between.
_MAGMA = np.array([(0, 0, 4), (81, 18, 124), (183, 55, 121), (252, 137, 97), (252, 253, 191)])
_VIRIDIS = np.array([(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)])
_GREYS = np.array([(210, 210, 210), (30, 30, 30)])

_GAP = 4  # white pixels between panels
_BLACK, _GOLD, _RED, _CYAN = (0, 0, 0), (255, 200, 0), (220, 20, 60), (0, 220, 230)
_PATH = (255, 0, 255)  # magenta: the path flown (it stands out on every ground class)


def class_colors() -> np.ndarray:
    """f32[len(CLASSES), 3] RGB in [0, 1] per class id; objects get distinct saturated colours."""
    colors = np.zeros((len(scenes.CLASSES), 3), np.float32)
    objects = 0
    for i, name in enumerate(scenes.CLASSES):
        if name in _PALETTE:
            colors[i] = _PALETTE[name]
        else:
            colors[i] = np.asarray(_OBJECT_COLORS[objects % len(_OBJECT_COLORS)]) / 255
            objects += 1
    return colors


def top_down(labels: np.ndarray) -> np.ndarray:
    """RGB image f32[Y, X, 3] in [0, 1] of the highest solid voxel of each column of labels
    u8[X, Y, Z] (row 0 = north edge), shaded by its height so that buildings and trees stand
    out."""
    labels = np.asarray(labels)
    solid = labels > 0
    height = np.where(solid.any(axis=2), labels.shape[2] - 1 - np.argmax(solid[:, :, ::-1], 2), 0)
    top = np.take_along_axis(labels, height[..., None], axis=2)[..., 0]
    shade = 0.6 + 0.4 * height / max(labels.shape[2] - 1, 1)
    rgb = class_colors()[top] * shade[..., None]
    return np.transpose(rgb, (1, 0, 2))[::-1]


def frame_rgb(labels: np.ndarray, instances: np.ndarray, colour_table: np.ndarray) -> np.ndarray:
    """u8[H, W, 3]: a camera frame as an RGB picture for a model that reads images (the agent
    runtime's `Frame.rgb`): each pixel the colour its object was painted (`scenes.COLOURS`,
    through colour_table u8[C, 256] of the scene), else its class colour; air is sky blue.
    labels, instances: u8[H, W] from `sim.render`."""
    labels, instances = np.asarray(labels), np.asarray(instances)
    named = np.zeros((len(scenes.COLOURS), 3), np.uint8)
    for i, name in enumerate(scenes.COLOURS):
        named[i] = scenes.COLOUR_RGB.get(name, (0, 0, 0))
    rgb = (class_colors()[labels] * 255).round().astype(np.uint8)
    colour = np.asarray(colour_table)[labels, instances]
    rgb = np.where((colour > 0)[..., None], named[colour], rgb)
    return np.where((labels == 0)[..., None], np.array([150, 190, 235], np.uint8), rgb)


def display_available() -> bool:
    """Whether a window can open: on Linux, a display server is named (DISPLAY or
    WAYLAND_DISPLAY); other systems are assumed to have a screen."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def resize(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize of image [H, W, ...] to [height, width, ...] (pixels)."""
    rows = np.arange(height) * image.shape[0] // height
    cols = np.arange(width) * image.shape[1] // width
    return image[rows[:, None], cols[None, :]]


def _ramp(values: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """u8[..., 3]: values in [0, 1] coloured by linear interpolation between RGB `stops`."""
    at = np.linspace(0.0, 1.0, len(stops))
    values = np.clip(values, 0.0, 1.0)
    channels = [np.interp(values, at, stops[:, c]) for c in range(3)]
    return np.stack(channels, axis=-1).round().astype(np.uint8)


def _pixel_centres(canvas: np.ndarray, centre: np.ndarray, reach: float):
    """Rows, columns (pixel-centre coordinates, broadcastable) and the slices of the canvas
    window within `reach` pixels of centre (row, col); None where that window is empty."""
    r0, c0 = (max(int(np.floor(v - reach)), 0) for v in centre)
    r1 = min(int(np.ceil(centre[0] + reach)) + 1, canvas.shape[0])
    c1 = min(int(np.ceil(centre[1] + reach)) + 1, canvas.shape[1])
    if r0 >= r1 or c0 >= c1:
        return None
    rows = np.arange(r0, r1)[:, None] + 0.5
    cols = np.arange(c0, c1)[None, :] + 0.5
    return rows, cols, (slice(r0, r1), slice(c0, c1))


def _disc(canvas, centre, radius: float, colour, inner: float = 0.0) -> None:
    """Paint the pixels whose centres lie at distance [inner, radius] of centre (row, col)."""
    window = _pixel_centres(canvas, centre, radius)
    if window is None:
        return
    rows, cols, where = window
    distance = np.hypot(rows - centre[0], cols - centre[1])
    canvas[where][(distance <= radius) & (distance >= inner)] = colour


def _polyline(canvas, points: np.ndarray, colour, width: float) -> None:
    """Paint the pixels within width / 2 of the polyline through points f64[N, 2] (row, col)."""
    if len(points) < 2:
        return
    segments = np.linalg.norm(np.diff(points, axis=0), axis=1)
    # samples half a pixel apart along each segment, each painted as a small disc
    steps = np.maximum(np.ceil(2 * segments).astype(int), 1)
    samples = np.concatenate(
        [
            a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
            for a, b, n in zip(points[:-1], points[1:], steps, strict=True)
        ]
    )
    reach = width / 2
    offsets = np.arange(-int(np.ceil(reach)), int(np.ceil(reach)) + 1)
    rows, cols = np.meshgrid(offsets, offsets, indexing="ij")
    keep = np.hypot(rows, cols) <= reach
    pixels = np.floor(samples)[:, None, :] + np.stack([rows[keep], cols[keep]], axis=-1)[None]
    pixels = pixels.reshape(-1, 2).astype(int)
    inside = (pixels >= 0).all(axis=1) & (pixels < np.array(canvas.shape[:2])).all(axis=1)
    canvas[pixels[inside, 0], pixels[inside, 1]] = colour


def _triangle(canvas, centre, direction, size: float, colour) -> None:
    """Paint an isosceles triangle of `size` pixels centred on centre (row, col), its tip along
    the unit vector direction (d_row, d_col)."""
    normal = np.array([-direction[1], direction[0]])
    corners = [
        centre + size * direction,
        centre - 0.6 * size * direction + 0.6 * size * normal,
        centre - 0.6 * size * direction - 0.6 * size * normal,
    ]
    window = _pixel_centres(canvas, centre, size)
    if window is None:
        return
    rows, cols, where = window
    # inside: on the same side of all three edges (the sign depends on the corners' winding)
    sides = [
        (b[0] - a[0]) * (cols - a[1]) - (b[1] - a[1]) * (rows - a[0])
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True)
    ]
    inside = np.all([side >= 0 for side in sides], axis=0) | np.all(
        [side <= 0 for side in sides], axis=0
    )
    canvas[where][inside] = colour


def _dashed_box(canvas, low, high, colour, dash: int = 6, width: int = 2) -> None:
    """Dashed outline of the box from low (row, col) to high (row, col), clipped to the canvas."""
    r0, c0 = np.floor(low).astype(int)
    r1, c1 = np.ceil(high).astype(int)
    rows, cols = np.arange(r0, r1), np.arange(c0, c1)
    on_rows, on_cols = rows[(rows - r0) // dash % 2 == 0], cols[(cols - c0) // dash % 2 == 0]
    height, full_width = canvas.shape[:2]
    for offset in range(width):
        for row in (r0 + offset, r1 - 1 - offset):
            if 0 <= row < height:
                canvas[row, on_cols[(on_cols >= 0) & (on_cols < full_width)]] = colour
        for col in (c0 + offset, c1 - 1 - offset):
            if 0 <= col < full_width:
                canvas[on_rows[(on_rows >= 0) & (on_rows < height)], col] = colour


class MapViews(NamedTuple):
    """The three maps of one env seen from above (map-grid axes [X, Y], x east, y north).

    attr: f32, the attraction map's max over height. expl: f32, the exploration map's max over
    height. obst_top: f32 in [0, 1], the highest occupied level of each column over the grid's
    height (0 where none is). occupied: bool, a column holds an occupied voxel."""

    attr: np.ndarray
    expl: np.ndarray
    obst_top: np.ndarray
    occupied: np.ndarray


def map_views(map_state: MapState) -> MapViews:
    """`MapViews` (host NumPy) of one env's `MapState` (host or device arrays, no batch axis)."""
    obst = np.asarray(map_state.obst) > 0
    depth = obst.shape[2]
    levels = np.arange(depth) / max(depth - 1, 1)
    return MapViews(
        attr=np.asarray(map_state.attr, np.float32).max(axis=2),
        expl=np.asarray(map_state.expl, np.float32).max(axis=2),
        obst_top=np.where(obst, levels, 0.0).max(axis=2),
        occupied=np.any(obst, axis=2),
    )


class StatePainter:
    """uint8 RGB pictures of the states of one `AerialObjectNav` (the panels of the module
    docstring). env: the environment; height: pixels of each panel (PANEL_HEIGHT).

    The scene panel's top-down view is built once per scene and kept.
    """

    def __init__(self, env: AerialObjectNav, height: int = PANEL_HEIGHT):
        self.env = env
        self.height = int(height)
        tasks = env.arrays.tasks
        self._scene_of_task = np.asarray(tasks.scene)
        self._goal_of_task = np.asarray(tasks.goal)
        self._scene_views: dict[int, np.ndarray] = {}

    def _scene_view(self, scene: int) -> np.ndarray:
        if scene not in self._scene_views:
            labels = np.asarray(self.env.arrays.labels[scene])
            rgb = (top_down(labels) * 255).round().astype(np.uint8)
            width = round(self.height * labels.shape[0] / labels.shape[1])
            self._scene_views[scene] = resize(rgb, self.height, width)
        return self._scene_views[scene]

    def _marker(self, panel, xy, low, extent, yaw) -> None:
        """The UAV's triangle on `panel`, which shows the box low + [0, extent] (m, x east, y
        north); its centre at xy (m)."""
        centre = self._to_pixel(panel, xy, low, extent)
        direction = np.array([-np.sin(yaw), np.cos(yaw)])  # north is up: +y is -row
        size = 0.04 * self.height
        _triangle(panel, centre, direction, 1.5 * size, _BLACK)
        _triangle(panel, centre, direction, size, _RED)

    @staticmethod
    def _to_pixel(panel, xy, low, extent) -> np.ndarray:
        """(row, col) pixel coordinates on `panel` (showing low + [0, extent], m) of xy (m)."""
        frac = (np.asarray(xy, np.float64)[:2] - low) / extent
        return np.array([(1.0 - frac[1]) * panel.shape[0], frac[0] * panel.shape[1]])

    def _map_panels(self, views: MapViews, origin, position, yaw: float) -> list[np.ndarray]:
        grid = self.env.config.grid
        width = round(self.height * grid.shape[0] / grid.shape[1])
        north_up = lambda rgb: resize(rgb.swapaxes(0, 1)[::-1], self.height, width)  # noqa: E731
        expl = views.expl
        panels = [
            north_up(_ramp(views.attr, _MAGMA)),
            north_up(_ramp(expl / max(float(expl.max()), 1e-6), _VIRIDIS)),
            north_up(
                np.where(views.occupied[..., None], _ramp(views.obst_top, _GREYS), np.uint8(255))
            ),
        ]
        xy = np.asarray(position)[:2] - np.asarray(origin)[:2]
        for panel in panels:
            self._marker(panel, xy, np.asarray(grid.origin[:2]), grid.extent[:2], yaw)
        return panels

    def draw(self, nav: NavState) -> np.ndarray:
        """u8[height, W, 3]: the picture of one environment's state `nav` (host or device
        arrays, no batch axis)."""
        return self.paint(
            int(nav.task), nav.origin, nav.position, float(nav.yaw), map_views(nav.maps)
        )

    def paint(
        self,
        task: int,
        origin,
        position,
        yaw: float,
        views: MapViews,
        path: np.ndarray | None = None,
        estimate: np.ndarray | None = None,
    ) -> np.ndarray:
        """u8[height, W, 3]: the picture of the UAV at `position` f32[3] (scene frame, m) with
        heading `yaw` (rad) in an episode of task `task` whose map is centred on `origin`
        f32[3] (its start), the maps seen as `views`; path f32[T, 3] (scene frame, m): the
        positions flown so far, drawn as a line on the scene panel; estimate f32[3]: a
        declared target, drawn there as a cyan disc."""
        scene = self._scene_view(int(self._scene_of_task[task])).copy()
        spec_extent = np.asarray(self.env.scene_grid.extent[:2])
        low = np.zeros(2)
        grid = self.env.config.grid
        region = np.asarray(origin)[:2] + np.asarray(grid.origin[:2])  # its south-west corner
        (r1, c0), (r0, c1) = (
            self._to_pixel(scene, corner, low, spec_extent)
            for corner in (region, region + grid.extent[:2])
        )
        _dashed_box(scene, (r0, c0), (r1, c1), _BLACK)
        goal = self._to_pixel(scene, self._goal_of_task[task], low, spec_extent)
        ring = self.env.config.success_radius * scene.shape[0] / spec_extent[1]
        _disc(scene, goal, ring, _GOLD, inner=ring - 1.5)
        dot = 0.02 * self.height
        _disc(scene, goal, dot, _BLACK)
        _disc(scene, goal, 0.7 * dot, _GOLD)
        if path is not None:
            points = np.array([self._to_pixel(scene, xy, low, spec_extent) for xy in path])
            _polyline(scene, points, _PATH, max(0.018 * self.height, 1.5))
        if estimate is not None:
            at = self._to_pixel(scene, estimate, low, spec_extent)
            _disc(scene, at, 1.4 * dot, _BLACK)
            _disc(scene, at, dot, _CYAN)
        self._marker(scene, position, low, spec_extent, yaw)
        gap = np.full((self.height, _GAP, 3), 255, np.uint8)
        panels = [scene, *self._map_panels(views, origin, position, yaw)]
        return np.concatenate([p for panel in panels for p in (gap, panel)][1:], axis=1)


class Window:
    """A matplotlib window that shows the latest picture (gymnasium's render_mode="human").

    fps: pictures per second; `show` waits 1 / fps after drawing so that a loop of steps plays at
    that rate. Matplotlib is imported on the first `show`.
    """

    def __init__(self, fps: float, title: str = "apex_jax"):
        self.fps = float(fps)
        self.title = title
        self._figure = None
        self._image = None

    def show(self, picture: np.ndarray) -> None:
        """Draw picture u8[H, W, 3] in the window (opened on the first call)."""
        import matplotlib.pyplot as plt

        if self._figure is None or not plt.fignum_exists(self._figure.number):
            height, width = picture.shape[:2]
            # no figure label: two windows of the same title must not share one figure
            self._figure = plt.figure(figsize=(width / 100, height / 100), dpi=100)
            if self._figure.canvas.manager is not None:
                self._figure.canvas.manager.set_window_title(self.title)
            axes = self._figure.add_axes((0.0, 0.0, 1.0, 1.0))
            axes.set_axis_off()
            self._image = axes.imshow(picture)
            plt.show(block=False)
        else:
            assert self._image is not None
            self._image.set_data(picture)
        plt.pause(1.0 / self.fps)

    def close(self) -> None:
        """Close the window (if it was opened)."""
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
            self._figure = self._image = None
