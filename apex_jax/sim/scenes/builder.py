"""The package's internal drawing tool: `Builder`, metre-level primitives over the voxel grids
of the one scene being generated (ground painting, templates, trees, fences, scattering) and the
seeded mirror / 90-degree symmetry that finishes it. The styles draw with it and `build_scene`
runs it; no `Builder` leaves the package."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from apex_jax.sim.scenes.classes import AIR, CLASS_U8, TEMPLATES
from apex_jax.sim.scenes.spec import MAX_INSTANCES, SceneSpec

__all__ = ["Builder"]


def _round(x: float) -> int:
    return int(math.floor(x + 0.5))


class Builder:
    """Mutable drawing surface used while one scene is generated: the package's internal tool
    (the styles draw with it, `build_scene` runs it; it never leaves the package)."""

    def __init__(self, spec: SceneSpec, rng: np.random.Generator):
        self.spec = spec
        self.rng = rng
        self.s = spec.voxel_size
        self.X, self.Y, self.Z = spec.shape
        self.W, self.D, self.H = spec.extent
        self.g = spec.ground_layers
        self.top = self.H - spec.surface_z  # metres of air above the ground surface
        self.ground = np.full((self.X, self.Y), CLASS_U8["grass"], np.uint8)
        self.vol = np.zeros(spec.shape, np.uint8)
        self.inst = np.zeros(spec.shape, np.uint8)  # 1 + object index within its class
        self.ground_inst = np.zeros((self.X, self.Y), np.uint8)
        self.objects: dict[str, list[tuple[float, float, float]]] = {}
        # voxel-centre coordinates (m) along x and y, for masks
        self.xc = (np.arange(self.X) + 0.5) * self.s
        self.yc = (np.arange(self.Y) + 0.5) * self.s

    # -- index conversion ---------------------------------------------------------------------
    def span(self, lo: float, hi: float) -> tuple[int, int]:
        """Voxel index range [i0, i1) of the metre interval [lo, hi) (unclipped, >= 1 voxel)."""
        i0 = _round(lo / self.s)
        return i0, max(i0 + 1, _round(hi / self.s))

    def zspan(self, z0: float, z1: float) -> tuple[int, int]:
        k0, k1 = self.span(z0, z1)
        return k0 + self.g, k1 + self.g

    def snap(self, x: float) -> float:
        """Nearest voxel-centre coordinate."""
        return (math.floor(x / self.s) + 0.5) * self.s

    def ground_ids(self, names) -> np.ndarray:
        return np.array([CLASS_U8[n] for n in names], np.uint8)

    # -- ground painting ----------------------------------------------------------------------
    def paint_rect(self, x0, y0, x1, y1, name):
        i0, i1 = self.span(x0, x1)
        j0, j1 = self.span(y0, y1)
        self.ground[max(i0, 0) : max(i1, 0), max(j0, 0) : max(j1, 0)] = CLASS_U8[name]

    def paint_mask(self, mask: np.ndarray, name: str, where: tuple[str, ...] | None = None):
        if where is not None:
            mask = mask & np.isin(self.ground, self.ground_ids(where))
        self.ground[mask] = CLASS_U8[name]

    def ellipse_mask(self, cx, cy, rx, ry) -> np.ndarray:
        return ((self.xc[:, None] - cx) / rx) ** 2 + ((self.yc[None, :] - cy) / ry) ** 2 <= 1.0

    def segment_mask(self, x0, y0, x1, y1, half_width) -> np.ndarray:
        """Columns whose centre lies within half_width of the segment (x0, y0)-(x1, y1)."""
        px, py = self.xc[:, None], self.yc[None, :]
        dx, dy = x1 - x0, y1 - y0
        t = np.clip(((px - x0) * dx + (py - y0) * dy) / max(dx * dx + dy * dy, 1e-9), 0.0, 1.0)
        return (px - (x0 + t * dx)) ** 2 + (py - (y0 + t * dy)) ** 2 <= half_width**2

    # -- objects --------------------------------------------------------------------------------
    def record(self, name, centre):
        self.objects.setdefault(name, []).append(centre)

    def next_instance(self, name) -> int:
        """Instance value (1 + index within the class) the next recorded `name` object gets."""
        return len(self.objects.get(name, ())) + 1

    def place(
        self,
        name,
        cx,
        cy,
        axis=0,
        ground_ok=None,
        margin=0.0,
        parts=None,
        z0=0.0,
        record=True,
        instance=0,
    ) -> bool:
        """Place a template (or explicit `parts`) centred on (cx, cy), length along x (axis 0)
        or y (axis 1). Refuses (returns False) unless the object lies inside the scene, its
        bounding box grown by `margin` metres is air, and the ground under its footprint is one
        of `ground_ok` (any ground if None). A recorded object's voxels get its instance value;
        an unrecorded one's get `instance`."""
        if record and len(self.objects.get(name, ())) >= MAX_INSTANCES:
            return False
        parts = TEMPLATES[name] if parts is None else parts
        boxes = []
        for cls, u0, v0, pz0, u1, v1, pz1 in parts:
            if axis == 0:
                x0, x1, y0, y1 = cx + u0, cx + u1, cy + v0, cy + v1
            else:
                x0, x1, y0, y1 = cx + v0, cx + v1, cy + u0, cy + u1
            boxes.append(
                (
                    CLASS_U8[cls],
                    *self.span(x0, x1),
                    *self.span(y0, y1),
                    *self.zspan(z0 + pz0, z0 + pz1),
                )
            )
        arr = np.array([b[1:] for b in boxes])
        i0, i1, j0, j1 = arr[:, 0].min(), arr[:, 1].max(), arr[:, 2].min(), arr[:, 3].max()
        k0, k1 = arr[:, 4].min(), arr[:, 5].max()
        if i0 < 0 or j0 < 0 or i1 > self.X or j1 > self.Y or k1 > self.Z or k0 < self.g:
            return False
        m = _round(margin / self.s)
        if self.vol[max(i0 - m, 0) : i1 + m, max(j0 - m, 0) : j1 + m, k0:k1].any():
            return False
        if (
            ground_ok is not None
            and not np.isin(self.ground[i0:i1, j0:j1], self.ground_ids(ground_ok)).all()
        ):
            return False
        value = self.next_instance(name) if record else instance
        for cls, a0, a1, b0, b1, c0, c1 in boxes:
            self.vol[a0:a1, b0:b1, c0:c1] = cls
            self.inst[a0:a1, b0:b1, c0:c1] = value
        if record:
            s = self.s
            self.record(name, ((i0 + i1) * s / 2, (j0 + j1) * s / 2, (k0 + k1) * s / 2))
        return True

    def place_ground_object(self, name, cx, cy, lx, ly, ground_ok, margin=1.0) -> bool:
        """A flush ground object (a pool): replaces the surface class over an lx x ly footprint
        whose surroundings (grown by `margin`) are `ground_ok` ground with air above."""
        if len(self.objects.get(name, ())) >= MAX_INSTANCES:
            return False
        i0, i1 = self.span(cx - lx / 2, cx + lx / 2)
        j0, j1 = self.span(cy - ly / 2, cy + ly / 2)
        m = _round(margin / self.s)
        a0, a1, b0, b1 = i0 - m, i1 + m, j0 - m, j1 + m
        if a0 < 0 or b0 < 0 or a1 > self.X or b1 > self.Y:
            return False
        if not np.isin(self.ground[a0:a1, b0:b1], self.ground_ids(ground_ok)).all():
            return False
        if self.vol[a0:a1, b0:b1, self.g : self.g + 1].any():
            return False
        self.ground[i0:i1, j0:j1] = CLASS_U8[name]
        self.ground_inst[i0:i1, j0:j1] = self.next_instance(name)
        s = self.s
        self.record(name, ((i0 + i1) * s / 2, (j0 + j1) * s / 2, (self.g - 0.5) * s))
        return True

    def box(self, name, x0, y0, x1, y1, h, ground_ok=None, margin=0.0, z0=0.0) -> bool:
        """An axis-aligned solid of height h (m) over the footprint [x0, x1) x [y0, y1)."""
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        hx, hy = (x1 - x0) / 2, (y1 - y0) / 2
        return self.place(
            name, cx, cy, 0, ground_ok, margin, parts=[(name, -hx, -hy, 0.0, hx, hy, h)], z0=z0
        )

    def tree(
        self,
        cx,
        cy,
        ground_ok=("grass", "dirt", "sidewalk", "plaza", "sand"),
        canopy=None,
        scale=1.0,
    ) -> bool:
        """A tree: a one-voxel trunk of 2-4 m and an ellipsoidal canopy 4-8 m wide on top; the
        trunk's column must be free and on `ground_ok`; the canopy fills air only."""
        rng = self.rng
        d = canopy if canopy is not None else rng.uniform(4.0, 8.0) * scale
        trunk = rng.uniform(2.0, 4.0) * scale
        ch = rng.uniform(0.7, 1.1) * d
        if trunk + ch > self.top - self.s or len(self.objects.get("tree", ())) >= MAX_INSTANCES:
            return False
        cx, cy = self.snap(cx), self.snap(cy)
        value = self.next_instance("tree")
        if not self.place(
            "tree",
            cx,
            cy,
            0,
            ground_ok,
            margin=1.0,
            parts=[("tree", -0.1, -0.1, 0.0, 0.1, 0.1, trunk)],
            record=False,
            instance=value,
        ):
            return False
        r = d / 2
        i0, i1 = self.span(cx - r, cx + r)
        j0, j1 = self.span(cy - r, cy + r)
        k0, k1 = self.zspan(trunk, trunk + ch)
        i0, j0 = max(i0, 0), max(j0, 0)
        i1, j1, k1 = min(i1, self.X), min(j1, self.Y), min(k1, self.Z)
        s = self.s
        zc = self.spec.surface_z + trunk + ch / 2
        x = (np.arange(i0, i1) + 0.5) * s - cx
        y = (np.arange(j0, j1) + 0.5) * s - cy
        z = (np.arange(k0, k1) + 0.5) * s - zc
        blob = (x[:, None, None] / r) ** 2 + (y[None, :, None] / r) ** 2 + (
            z[None, None, :] / (ch / 2)
        ) ** 2 <= 1.0
        region = self.vol[i0:i1, j0:j1, k0:k1]
        canopy = blob & (region == AIR)
        region[canopy] = CLASS_U8["tree"]
        self.inst[i0:i1, j0:j1, k0:k1][canopy] = value
        self.record("tree", (cx, cy, zc))
        return True

    def fence(self, x0, y0, x1, y1, h=1.0):
        """A one-voxel-thick fence along an axis-aligned segment; fills air only."""
        i0, i1 = self.span(min(x0, x1), max(x0, x1))
        j0, j1 = self.span(min(y0, y1), max(y0, y1))
        k0, k1 = self.zspan(0.0, h)
        i0, j0, i1, j1 = max(i0, 0), max(j0, 0), min(i1, self.X), min(j1, self.Y)
        if i1 <= i0 or j1 <= j0:
            return
        region = self.vol[i0:i1, j0:j1, k0:k1]
        air = region == AIR
        region[air] = CLASS_U8["fence"]
        if self.next_instance("fence") > MAX_INSTANCES:  # drawn, but no longer tracked
            return
        self.inst[i0:i1, j0:j1, k0:k1][air] = self.next_instance("fence")
        s = self.s
        self.record("fence", ((i0 + i1) * s / 2, (j0 + j1) * s / 2, (k0 + k1) * s / 2))

    def scatter(self, n, tries, sampler: Callable[[], tuple], placer: Callable[..., bool]) -> int:
        """Try up to `tries` samples until `n` placements succeed; returns how many did."""
        done = 0
        for _ in range(tries):
            if done >= n:
                break
            if placer(*sampler()):
                done += 1
        return done

    def building_height(self, lo, hi) -> float:
        cap = self.top - 2.0 * self.s
        return float(min(self.rng.uniform(lo, hi), cap))

    # -- finishing ----------------------------------------------------------------------------
    def finish(self, symmetric=True) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(labels, instances, objects) of the drawn scene, after the seeded mirror / 90-degree
        symmetry (applied alike to the grids and the object centres)."""
        labels, inst = self.vol, self.inst
        labels[:, :, : self.g] = self.ground[:, :, None]
        # Later ground painting may cover a flush object: its value leaves with its class.
        ground_inst = np.where(self.ground == CLASS_U8["pool"], self.ground_inst, 0)
        inst[:, :, : self.g] = ground_inst[:, :, None]
        objects = {k: np.asarray(v, np.float64).reshape(-1, 3) for k, v in self.objects.items()}
        if symmetric:
            square = self.X == self.Y
            code = int(self.rng.integers(8 if square else 4))
            if code & 4:
                labels, inst = labels.transpose(1, 0, 2), inst.transpose(1, 0, 2)
                for v in objects.values():
                    v[:, [0, 1]] = v[:, [1, 0]]
            if code & 1:
                labels, inst = labels[::-1], inst[::-1]
                for v in objects.values():
                    v[:, 0] = self.W - v[:, 0]
            if code & 2:
                labels, inst = labels[:, ::-1], inst[:, ::-1]
                for v in objects.values():
                    v[:, 1] = self.D - v[:, 1]
        labels = np.ascontiguousarray(labels, np.uint8)
        inst = np.ascontiguousarray(np.where(labels != AIR, inst, 0), np.uint8)
        return labels, inst, {k: v.astype(np.float32) for k, v in sorted(objects.items())}
