"""The scene styles: their names (`STYLES`), the classes each always places (`STYLE_CLASSES`)
and their layouts (`STYLE_FNS`: each draws one style's world on a `Builder`), made of shared
pieces of street furniture (street grids, traffic, sidewalk furniture, plazas, playgrounds,
residential lots, pocket parks, campsites)."""

from __future__ import annotations

import math

import numpy as np

from apex_jax.sim.scenes.builder import Builder
from apex_jax.sim.scenes.classes import CLASS_U8

__all__ = ["MIN_EXTENT", "STYLE_CLASSES", "STYLE_FNS", "STYLES"]

STYLES: tuple[str, ...] = ("downtown", "residential", "park", "waterfront")
"""The scene styles; a style's index here seeds its random streams (`build_scene`)."""

MIN_EXTENT = 48.0
"""Smallest horizontal scene size (m) the styles can lay out."""

STYLE_CLASSES: dict[str, tuple[str, ...]] = {
    "downtown": (
        "road",
        "sidewalk",
        "plaza",
        "building",
        "tree",
        "car",
        "bus",
        "bench",
        "fountain",
        "lamp post",
    ),
    "residential": (
        "grass",
        "road",
        "sidewalk",
        "driveway",
        "house",
        "roof",
        "fence",
        "tree",
        "car",
        "pool",
        "playground",
        "sandbox",
        "bench",
    ),
    "park": (
        "grass",
        "dirt",
        "water",
        "road",
        "tree",
        "tent",
        "campfire",
        "picnic table",
        "bench",
        "boat",
        "playground",
        "sandbox",
        "lamp post",
        "car",
    ),
    "waterfront": (
        "sand",
        "water",
        "road",
        "sidewalk",
        "pier",
        "building",
        "tree",
        "umbrella",
        "beach chair",
        "boat",
        "car",
        "bench",
        "lamp post",
    ),
}
"""Classes each style always places (on the default `SceneSpec`; tiny scenes may lack some)."""

# --------------------------------------------------------------------------------------------
# Shared layout pieces
# --------------------------------------------------------------------------------------------


def _road_centres(b: Builder, length: float, pitch: float) -> list[float]:
    start = b.rng.uniform(0.35, 0.75) * pitch
    out = []
    c = start
    while c < length - 0.25 * pitch:
        out.append(float(c + b.rng.uniform(-4.0, 4.0)))
        c += pitch
    return out


def _street_grid(b: Builder, pitch: tuple[float, float], road_w: float, side_w: float):
    """Paint roads (with sidewalks) along x and y; return road centres and the blocks between
    them as (x0, y0, x1, y1) inner rectangles (sidewalks excluded)."""
    xs = _road_centres(b, b.W, b.rng.uniform(*pitch))
    ys = _road_centres(b, b.D, b.rng.uniform(*pitch))
    half = road_w / 2 + side_w
    for c in xs:
        b.paint_rect(c - half, 0.0, c + half, b.D, "sidewalk")
    for c in ys:
        b.paint_rect(0.0, c - half, b.W, c + half, "sidewalk")
    for c in xs:
        b.paint_rect(c - road_w / 2, 0.0, c + road_w / 2, b.D, "road")
    for c in ys:
        b.paint_rect(0.0, c - road_w / 2, b.W, c + road_w / 2, "road")

    def intervals(cs, length):
        edges = [0.0] + [e for c in cs for e in (c - half, c + half)] + [length]
        return [
            (edges[i], edges[i + 1])
            for i in range(0, len(edges), 2)
            if edges[i + 1] - edges[i] >= 12.0
        ]

    blocks = [(x0, y0, x1, y1) for x0, x1 in intervals(xs, b.W) for y0, y1 in intervals(ys, b.D)]
    return xs, ys, blocks


def _road_traffic(b: Builder, xs, ys, road_w, p_parked, n_buses, p_moving=0.08):
    """Parked cars along both kerbs, a few moving cars and `n_buses` buses in the inner lanes."""
    rng = b.rng
    kerb = road_w / 2 - 1.4
    inner = road_w / 4 if road_w >= 8 else 0.0
    roads = [(c, 1, b.D) for c in xs] + [(c, 0, b.W) for c in ys]  # (centre, axis of travel, len)
    for c, axis, length in roads:
        t = rng.uniform(2.0, 8.0)
        while t < length - 3.0:
            for side in (-1, 1):
                if rng.random() < p_parked:
                    off = c + side * kerb
                    x, y = (off, t) if axis == 1 else (t, off)
                    b.place("car", x, y, axis, ("road",), margin=0.5)
                if rng.random() < p_moving:
                    off = c + side * inner
                    x, y = (off, t) if axis == 1 else (t, off)
                    b.place("car", x, y, axis, ("road",), margin=1.0)
            t += rng.uniform(6.0, 8.0)
    if roads and n_buses:
        for _ in range(4 * n_buses):
            if len(b.objects.get("bus", [])) >= n_buses:
                break
            c, axis, length = roads[rng.integers(len(roads))]
            t = rng.uniform(8.0, max(length - 8.0, 8.5))
            off = c + rng.choice([-1, 1]) * inner
            x, y = (off, t) if axis == 1 else (t, off)
            b.place("bus", x, y, axis, ("road",), margin=1.0)


def _sidewalk_furniture(
    b: Builder, xs, ys, road_w, side_w, lamp_every=(18.0, 25.0), p_bench=0.25, p_tree=0.25
):
    """Lamp posts at the kerb, benches at the back of the sidewalk, street trees."""
    rng = b.rng
    roads = [(c, 1, b.D) for c in xs] + [(c, 0, b.W) for c in ys]
    for c, axis, length in roads:
        for side in (-1, 1):
            t = rng.uniform(3.0, 10.0)
            while t < length - 2.0:
                lamp = c + side * (road_w / 2 + 0.5)
                back = c + side * (road_w / 2 + side_w - 0.6)
                mid = c + side * (road_w / 2 + side_w / 2)

                def xy(o, tt=t, a=axis):
                    return (o, tt) if a == 1 else (tt, o)

                b.place("lamp post", *xy(lamp), axis, ("sidewalk",))
                if rng.random() < p_bench:
                    b.place("bench", *xy(back), axis, ("sidewalk",), margin=0.5)
                if side_w >= 3.0 and rng.random() < p_tree:
                    b.tree(*xy(mid), ground_ok=("sidewalk",), scale=0.8)
                t += rng.uniform(*lamp_every)


def _plaza(b: Builder, x0, y0, x1, y1, trees=True):
    """A paved plaza: a fountain in the middle, benches around it, lamp posts, a few trees."""
    rng = b.rng
    b.paint_rect(x0, y0, x1, y1, "plaza")
    cx, cy = b.snap((x0 + x1) / 2), b.snap((y0 + y1) / 2)
    if min(x1 - x0, y1 - y0) >= 10.0:
        b.place("fountain", cx, cy, 0, ("plaza",), margin=1.0)
    r = min(7.0, min(x1 - x0, y1 - y0) / 2 - 1.5)
    for k in range(4):
        ang = k * math.pi / 2 + rng.uniform(-0.3, 0.3)
        b.place(
            "bench",
            cx + r * math.cos(ang),
            cy + r * math.sin(ang),
            1 if k % 2 == 0 else 0,
            ("plaza",),
            margin=0.5,
        )
    for px, py in (
        (x0 + 1.5, y0 + 1.5),
        (x1 - 1.5, y0 + 1.5),
        (x0 + 1.5, y1 - 1.5),
        (x1 - 1.5, y1 - 1.5),
    ):
        b.place("lamp post", px, py, 0, ("plaza",))
    if trees:
        b.scatter(
            int(rng.integers(2, 6)),
            20,
            lambda: (rng.uniform(x0 + 3, x1 - 3), rng.uniform(y0 + 3, y1 - 3)),
            lambda x, y: (
                b.tree(x, y, ("plaza",), scale=0.8)
                if (abs(x - cx) > 6 or abs(y - cy) > 6)
                else False
            ),
        )


def _playground_area(b: Builder, x0, y0, x1, y1, surface="sand", ground_ok=None):
    """A playground on `surface` with a sandbox next to it and benches around."""
    rng = b.rng
    b.paint_rect(x0, y0, x1, y1, surface)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    ok = (surface,) if ground_ok is None else ground_ok
    placed = b.place(
        "playground", b.snap(cx - 2.0), b.snap(cy), int(rng.integers(2)), ok, margin=0.5
    )
    b.scatter(
        1,
        15,
        lambda: (rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)),
        lambda x, y: b.place("sandbox", b.snap(x), b.snap(y), 0, ok, margin=1.0),
    )
    b.scatter(
        2,
        15,
        lambda: (rng.uniform(x0 - 2, x1 + 2), rng.choice([y0 - 1.5, y1 + 1.5])),
        lambda x, y: b.place("bench", x, y, 0, None, margin=0.5),
    )
    return placed


def _lots(b: Builder, x0, y0, x1, y1):
    """Residential lots along the block's y-facing sides: house, driveway + car, garden."""
    rng = b.rng
    depth = y1 - y0
    rows = (
        [("low", y0, y0 + depth / 2), ("high", y0 + depth / 2, y1)]
        if depth >= 34
        else [("low", y0, y1)]
    )
    for front, ly0, ly1 in rows:
        ld = ly1 - ly0
        u = x0
        while u < x1 - 10.0:
            lw = min(rng.uniform(16.0, 24.0), x1 - u)
            if x1 - (u + lw) < 10.0:
                lw = x1 - u
            _lot(b, u, ly0, u + lw, ly1, front, ld)
            u += lw


def _lot(b: Builder, lx0, ly0, lx1, ly1, front, ld):
    rng = b.rng
    lw = lx1 - lx0

    def rect(u0, v0, u1, v1):  # lot-local (u along frontage, v depth from the front) -> world
        if front == "low":
            return lx0 + u0, ly0 + v0, lx0 + u1, ly0 + v1
        return lx0 + u0, ly1 - v1, lx0 + u1, ly1 - v0

    def point(u, v):
        x0, y0, x1, y1 = rect(u, v, u, v)
        return x0, y0

    hw = min(rng.uniform(8.0, 12.0), lw - 7.0)
    hd = min(rng.uniform(8.0, 11.0), ld - 10.0)
    if hw < 5.0 or hd < 5.0:
        return
    setback = rng.uniform(4.0, 7.0)
    drive_left = rng.random() < 0.5
    if drive_left:
        du0, hu0 = 1.0, 5.0 + rng.uniform(0.0, max(lw - hw - 6.0, 0.0))
    else:
        hu0 = 1.0 + rng.uniform(0.0, max(lw - hw - 6.0, 0.0))
        du0 = min(hu0 + hw + 1.0, lw - 4.0)
    # house walls + a two-step roof
    h = rng.uniform(5.0, 7.0)
    hx0, hy0, hx1, hy1 = rect(hu0, setback, hu0 + hw, setback + hd)
    cx, cy = (hx0 + hx1) / 2, (hy0 + hy1) / 2
    parts = _house_parts(hx1 - hx0, hy1 - hy0, h)
    if not b.place("house", cx, cy, 0, ("grass",), margin=1.0, parts=parts):
        return
    # driveway from the front edge alongside the house, with a car
    dx0, dy0, dx1, dy1 = rect(du0, 0.0, du0 + 3.0, setback + min(hd, 7.0))
    b.paint_rect(dx0, dy0, dx1, dy1, "driveway")
    if rng.random() < 0.7:
        vx, vy = point(du0 + 1.5, 3.5)
        b.place("car", b.snap(vx), vy, 1, ("driveway",), margin=0.0)
    # back garden
    gv0, gv1 = setback + hd + 1.5, ld - 1.5
    if gv1 - gv0 >= 5.0:

        def garden_point():
            return point(rng.uniform(1.5, lw - 1.5), rng.uniform(gv0, gv1))

        if rng.random() < 0.45:
            pw, pd = rng.choice([(8.0, 4.0), (6.0, 3.0), (10.0, 5.0)])
            b.scatter(
                1,
                8,
                garden_point,
                lambda x, y: b.place_ground_object(
                    "pool", b.snap(x), b.snap(y), pw, pd, ("grass",)
                ),
            )
        if rng.random() < 0.3:
            b.scatter(
                1,
                8,
                garden_point,
                lambda x, y: b.place("sandbox", b.snap(x), b.snap(y), 0, ("grass",), margin=0.5),
            )
        if rng.random() < 0.12:
            b.scatter(
                1,
                8,
                garden_point,
                lambda x, y: b.place(
                    "playground", b.snap(x), b.snap(y), int(rng.integers(2)), ("grass",), margin=0.5
                ),
            )
        if rng.random() < 0.2:
            b.scatter(
                1,
                8,
                garden_point,
                lambda x, y: b.place("picnic table", x, y, 0, ("grass",), margin=0.5),
            )
        b.scatter(
            int(rng.integers(0, 3)),
            10,
            garden_point,
            lambda x, y: b.tree(x, y, ("grass",), scale=0.9),
        )
    # fences: the back edge and the rear part of both sides
    fv = setback + hd / 2
    for a, c_, d_, e_ in (
        (0.0, ld - 0.5, lw, ld - 0.5),
        (0.5, fv, 0.5, ld),
        (lw - 0.5, fv, lw - 0.5, ld),
    ):
        fx0, fy0, fx1, fy1 = rect(a, c_, d_, e_)
        b.fence(fx0, fy0, fx1, fy1)


def _house_parts(w, d, h):
    """A house of w x d m footprint: walls of height h and a two-step roof (2 m) on top."""
    ex, ey = w / 2, d / 2
    return [
        ("house", -ex, -ey, 0.0, ex, ey, h),
        ("roof", -ex, -ey, h, ex, ey, h + 1.0),
        ("roof", -ex + 1.5, -ey + 1.5, h + 1.0, ex - 1.5, ey - 1.5, h + 2.0),
    ]


def _pocket_park(b: Builder, x0, y0, x1, y1):
    rng = b.rng
    b.paint_rect(x0, y0, x1, y1, "grass")
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    hw, hh = min(9.0, (x1 - x0) / 2 - 2), min(8.0, (y1 - y0) / 2 - 2)
    _playground_area(b, cx - hw, cy - hh, cx + hw, cy + hh, "sand")
    b.scatter(
        int(rng.integers(4, 9)),
        30,
        lambda: (rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)),
        lambda x, y: b.tree(x, y, ("grass",)),
    )
    b.scatter(
        int(rng.integers(1, 3)),
        15,
        lambda: (rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)),
        lambda x, y: b.place("picnic table", x, y, 0, ("grass",), margin=0.5),
    )
    b.scatter(
        2,
        10,
        lambda: (rng.uniform(x0 + 1, x1 - 1), rng.uniform(y0 + 1, y1 - 1)),
        lambda x, y: b.place("lamp post", x, y, 0, ("grass",), margin=0.5),
    )


def _central(blocks, b: Builder):
    """Index of the block whose centre is nearest the scene centre."""
    d = [
        ((x0 + x1) / 2 - b.W / 2) ** 2 + ((y0 + y1) / 2 - b.D / 2) ** 2 for x0, y0, x1, y1 in blocks
    ]
    return int(np.argmin(d))


# --------------------------------------------------------------------------------------------
# Styles
# --------------------------------------------------------------------------------------------


def _blocks(b: Builder, pitch, road_w, side_w, p_special):
    """Street grid, its blocks (the whole scene if none) and which blocks are special (each with
    probability p_special, and at least the central one)."""
    xs, ys, blocks = _street_grid(b, pitch, road_w, side_w)
    if not blocks:
        blocks = [(0.0, 0.0, b.W, b.D)]
    special = [b.rng.random() < p_special for _ in blocks]
    if not any(special):
        special[_central(blocks, b)] = True
    return xs, ys, blocks, special


def _downtown(b: Builder):
    rng = b.rng
    road_w, side_w = 10.0, 4.0
    xs, ys, blocks, plaza = _blocks(b, (55.0, 75.0), road_w, side_w, 0.2)
    for (x0, y0, x1, y1), is_plaza in zip(blocks, plaza, strict=True):
        if is_plaza:
            _plaza(b, x0, y0, x1, y1)
            continue
        b.paint_rect(x0, y0, x1, y1, "plaza")
        # split the block into 1-3 lots along its longer side, one building per lot
        along_x = (x1 - x0) >= (y1 - y0)
        length = (x1 - x0) if along_x else (y1 - y0)
        n = int(np.clip(length // 22, 1, 3))
        edges = np.linspace(0.0, length, n + 1)
        edges[1:-1] += rng.uniform(-0.15, 0.15, n - 1) * length / n
        for a, c in zip(edges[:-1], edges[1:], strict=True):
            e = rng.uniform(1.0, 3.0, 4)  # insets from the lot's edges
            if along_x:
                fx0, fx1, fy0, fy1 = x0 + a + e[0], x0 + c - e[1], y0 + e[2], y1 - e[3]
            else:
                fx0, fx1, fy0, fy1 = x0 + e[0], x1 - e[1], y0 + a + e[2], y0 + c - e[3]
            if fx1 - fx0 < 8.0 or fy1 - fy0 < 8.0:
                continue
            h = b.building_height(15.0, 60.0)
            if rng.random() < 0.3 and fx1 - fx0 > 14 and fy1 - fy0 > 14:
                # a tower on a podium
                ph = min(h, rng.uniform(6.0, 12.0))
                ix, iy = (fx1 - fx0) * 0.25, (fy1 - fy0) * 0.25
                cx, cy = (fx0 + fx1) / 2, (fy0 + fy1) / 2
                ex, ey = (fx1 - fx0) / 2, (fy1 - fy0) / 2
                b.place(
                    "building",
                    cx,
                    cy,
                    0,
                    ("plaza",),
                    parts=[
                        ("building", -ex, -ey, 0.0, ex, ey, ph),
                        ("building", -ex + ix, -ey + iy, ph, ex - ix, ey - iy, max(h, ph + 1.0)),
                    ],
                )
            else:
                b.box("building", fx0, fy0, fx1, fy1, h, ("plaza",))
    _road_traffic(b, xs, ys, road_w, p_parked=0.35, n_buses=int(rng.integers(2, 6)))
    _sidewalk_furniture(b, xs, ys, road_w, side_w)


def _residential(b: Builder):
    rng = b.rng
    road_w, side_w = 8.0, 2.0
    xs, ys, blocks, park = _blocks(b, (62.0, 80.0), road_w, side_w, 0.12)
    for (x0, y0, x1, y1), is_park in zip(blocks, park, strict=True):
        if is_park:
            _pocket_park(b, x0, y0, x1, y1)
        else:
            _lots(b, x0, y0, x1, y1)
    # guarantee the garden classes somewhere (tiny scenes, unlucky seeds)
    for name in ("pool", "sandbox"):
        if name not in b.objects:
            b.scatter(
                1,
                200,
                lambda: (rng.uniform(2, b.W - 2), rng.uniform(2, b.D - 2)),
                (
                    lambda x, y: b.place_ground_object(
                        "pool", b.snap(x), b.snap(y), 6.0, 3.0, ("grass",)
                    )
                )
                if name == "pool"
                else (
                    lambda x, y: b.place("sandbox", b.snap(x), b.snap(y), 0, ("grass",), margin=0.5)
                ),
            )
    _road_traffic(b, xs, ys, road_w, p_parked=0.12, n_buses=int(rng.integers(0, 2)), p_moving=0.04)
    _sidewalk_furniture(
        b, xs, ys, road_w, side_w, lamp_every=(25.0, 35.0), p_bench=0.08, p_tree=0.0
    )


def _park(b: Builder):
    rng = b.rng
    W, D = b.W, b.D
    scale = min(W, D) / 256.0
    # a road with sidewalks along the south edge (the symmetry turns it to any edge)
    road_y0 = 2.0
    b.paint_rect(0.0, road_y0, W, road_y0 + 12.0, "sidewalk")
    b.paint_rect(0.0, road_y0 + 2.0, W, road_y0 + 10.0, "road")
    # dirt paths: two or three long lines across the lawn
    for _ in range(int(rng.integers(2, 4))):
        if rng.random() < 0.5:
            x = rng.uniform(0.2, 0.8) * W
            m = b.segment_mask(x, road_y0 + 12, x + rng.uniform(-0.3, 0.3) * W, D, 1.5)
        else:
            y = rng.uniform(0.3, 0.85) * D
            m = b.segment_mask(0.0, y, W, y + rng.uniform(-0.2, 0.2) * D, 1.5)
        b.paint_mask(m, "dirt", where=("grass",))
    # pond with a pier, boats and benches on its shore
    rx, ry = rng.uniform(18.0, 32.0) * max(scale, 0.5), rng.uniform(14.0, 26.0) * max(scale, 0.5)
    pcx = rng.uniform(rx + 4, W - rx - 4)
    pcy = rng.uniform(road_y0 + 16 + ry, D - ry - 4)
    pond = b.ellipse_mask(pcx, pcy, rx, ry)
    b.paint_mask(pond, "water")
    shore = b.ellipse_mask(pcx, pcy, rx + 3.0, ry + 3.0) & ~pond
    b.paint_mask(shore, "grass", where=("dirt",))
    pier_len = 0.45 * rx
    b.box("pier", pcx - rx - 1.0, b.snap(pcy) - 1.0, pcx - rx + pier_len, b.snap(pcy) + 1.0, 0.5)
    b.place("boat", b.snap(pcx - rx + pier_len * 0.6), b.snap(pcy) + 3.0, 0, ("water",), margin=0.5)
    b.scatter(
        int(rng.integers(2, 5)),
        40,
        lambda: (rng.uniform(pcx - rx, pcx + rx), rng.uniform(pcy - ry, pcy + ry)),
        lambda x, y: b.place(
            "boat", b.snap(x), b.snap(y), int(rng.integers(2)), ("water",), margin=1.0
        ),
    )
    angles = rng.uniform(0, 2 * math.pi, 12)
    b.scatter(
        4,
        12,
        lambda: (angles[rng.integers(12)],),
        lambda a: b.place(
            "bench",
            pcx + (rx + 4) * math.cos(a),
            pcy + (ry + 4) * math.sin(a),
            int(abs(math.cos(a)) > 0.7),
            ("grass", "dirt"),
            margin=0.5,
        ),
    )

    def lawn_point(margin=4.0):
        return rng.uniform(margin, W - margin), rng.uniform(road_y0 + 12 + margin, D - margin)

    # playground on sand with a sandbox and benches
    for _ in range(30):
        px, py = lawn_point(14.0)
        if (px - pcx) ** 2 / (rx + 14) ** 2 + (py - pcy) ** 2 / (ry + 14) ** 2 > 1.0:
            break
    _playground_area(b, px - 8.0, py - 7.0, px + 8.0, py + 7.0, "sand")
    # tree clusters, with campsites next to some of them
    n_clusters = max(2, int(round(rng.uniform(5, 9) * scale * scale)))
    clusters = []
    for _ in range(n_clusters):
        for _ in range(20):
            cx, cy = lawn_point(10.0)
            if ((cx - pcx) / (rx + 10)) ** 2 + ((cy - pcy) / (ry + 10)) ** 2 > 1.0 and (
                abs(cx - px) > 18 or abs(cy - py) > 18
            ):
                break
        sigma = rng.uniform(6.0, 12.0)
        before = len(b.objects.get("tree", []))
        b.scatter(
            int(rng.integers(12, 25)),
            80,
            lambda cx=cx, cy=cy, sigma=sigma: (rng.normal(cx, sigma), rng.normal(cy, sigma)),
            lambda x, y: b.tree(x, y, ("grass",)),
        )
        clusters.append(b.objects.get("tree", [])[before:])
    b.scatter(
        int(rng.integers(25, 45) * scale * scale) + 3,
        120,
        lawn_point,
        lambda x, y: b.tree(x, y, ("grass",)),
    )
    n_camps = max(1, min(len(clusters), int(rng.integers(2, 4))))
    for trees in [c for c in clusters if c][:n_camps]:
        _campsite(b, trees)
    # picnic tables on the lawns near trees, benches and lamp posts along the paths
    all_trees = b.objects.get("tree", [])
    if all_trees:

        def near_tree():
            t = all_trees[rng.integers(len(all_trees))]
            a, r = rng.uniform(0, 2 * math.pi), rng.uniform(5.0, 9.0)
            return t[0] + r * math.cos(a), t[1] + r * math.sin(a)

        b.scatter(
            int(rng.integers(3, 7)),
            40,
            near_tree,
            lambda x, y: b.place(
                "picnic table", x, y, int(rng.integers(2)), ("grass",), margin=0.5
            ),
        )
    dirt = np.argwhere(b.ground == CLASS_U8["dirt"])
    if len(dirt):

        def path_point():
            i, j = dirt[rng.integers(len(dirt))]
            return (i + 0.5) * b.s + rng.choice([-2.5, 2.5]), (j + 0.5) * b.s

        b.scatter(
            int(rng.integers(5, 10)),
            60,
            path_point,
            lambda x, y: b.place("bench", x, y, int(rng.integers(2)), ("grass",), margin=0.5),
        )
        b.scatter(
            int(rng.integers(5, 10)),
            60,
            path_point,
            lambda x, y: b.place("lamp post", x, y, 0, ("grass",), margin=1.0),
        )
    _road_traffic(
        b, [], [road_y0 + 6.0], 8.0, p_parked=0.4, n_buses=int(rng.integers(0, 2)), p_moving=0.0
    )
    _sidewalk_furniture(
        b, [], [road_y0 + 6.0], 8.0, 2.0, lamp_every=(20.0, 30.0), p_bench=0.1, p_tree=0.0
    )


def _campsite(b: Builder, trees):
    """Tents 3.5-8 m from trees of a cluster, campfires beside tents, picnic tables nearby."""
    rng = b.rng
    n_tents = int(rng.integers(3, 7))

    def by_tree():
        t = trees[rng.integers(len(trees))]
        a, r = rng.uniform(0, 2 * math.pi), rng.uniform(3.5, 8.0)
        return t[0] + r * math.cos(a), t[1] + r * math.sin(a)

    before = len(b.objects.get("tent", []))
    b.scatter(
        n_tents,
        80,
        by_tree,
        lambda x, y: b.place(
            "tent", b.snap(x), b.snap(y), int(rng.integers(2)), ("grass", "dirt"), margin=1.0
        ),
    )
    tents = b.objects.get("tent", [])[before:]
    for tent in tents:
        if rng.random() < 0.6:

            def by_tent(tent=tent):
                a, r = rng.uniform(0, 2 * math.pi), rng.uniform(3.0, 5.0)
                return tent[0] + r * math.cos(a), tent[1] + r * math.sin(a)

            def fire(x, y):
                if not b.place("campfire", b.snap(x), b.snap(y), 0, ("grass", "dirt"), margin=1.0):
                    return False
                b.paint_mask(
                    b.ellipse_mask(b.snap(x), b.snap(y), 1.6, 1.6), "dirt", where=("grass",)
                )
                return True

            b.scatter(1, 10, by_tent, fire)
        if rng.random() < 0.4:

            def by_tent2(tent=tent):
                a, r = rng.uniform(0, 2 * math.pi), rng.uniform(4.0, 7.0)
                return tent[0] + r * math.cos(a), tent[1] + r * math.sin(a)

            b.scatter(
                1,
                10,
                by_tent2,
                lambda x, y: b.place(
                    "picnic table", x, y, int(rng.integers(2)), ("grass", "dirt"), margin=0.5
                ),
            )


def _waterfront(b: Builder):
    rng = b.rng
    W, D = b.W, b.D
    # shoreline y_s(x): water north of it
    base = rng.uniform(0.55, 0.65) * D
    amp, wavelength, phase = rng.uniform(2.0, 6.0), rng.uniform(60.0, 150.0), rng.uniform(0, 6.3)
    ys = base + amp * np.sin(2 * math.pi * b.xc / wavelength + phase)  # per column
    water = b.yc[None, :] >= ys[:, None]
    beach_w = rng.uniform(22.0, 32.0) * max(min(W, D) / 256.0, 0.6)
    y_p = float(ys.min() - beach_w)  # the promenade's seaward edge
    sand = (b.yc[None, :] >= y_p) & ~water
    b.paint_mask(sand, "sand")
    b.paint_mask(water, "water")
    # promenade: sidewalk 5 m, road 10 m, sidewalk 3 m
    b.paint_rect(0.0, y_p - 18.0, W, y_p, "sidewalk")
    b.paint_rect(0.0, y_p - 15.0, W, y_p - 5.0, "road")
    # piers across the beach into the water, boats moored beside them
    n_piers = int(rng.integers(1, 3))
    for k in range(n_piers):
        px = b.snap(W * (k + 1) / (n_piers + 1) + rng.uniform(-10, 10))
        length = rng.uniform(20.0, 35.0)
        i = int(np.clip(px // b.s, 0, b.X - 1))
        y_end = min(float(ys[i]) + length, D - 4.0)
        b.box("pier", px - 1.5, y_p, px + 1.5, y_end, 0.5)
        for side in (-1, 1):
            for t in np.arange(float(ys[i]) + 5.0, y_end - 3.0, 8.0):
                if rng.random() < 0.6:
                    b.place("boat", px + side * 4.0, b.snap(t), 1, ("water",), margin=0.5)
    # boats out on the water
    b.scatter(
        int(rng.integers(4, 10)),
        60,
        lambda: (rng.uniform(4, W - 4), rng.uniform(base + 8, D - 4)),
        lambda x, y: b.place(
            "boat", b.snap(x), b.snap(y), int(rng.integers(2)), ("water",), margin=2.0
        ),
    )
    # umbrellas on the sand, beach chairs beside them, a few chairs alone
    sand_y0, sand_y1 = y_p + 2.0, float(ys.min())
    n_umb = max(6, int(rng.integers(14, 30) * W / 256.0))
    before = len(b.objects.get("umbrella", []))
    b.scatter(
        n_umb,
        8 * n_umb,
        lambda: (rng.uniform(3, W - 3), rng.uniform(sand_y0, sand_y1)),
        lambda x, y: b.place("umbrella", b.snap(x), b.snap(y), 0, ("sand",), margin=1.0),
    )
    for u in b.objects.get("umbrella", [])[before:]:
        for _ in range(int(rng.integers(1, 3))):
            dx, dy = rng.choice([(2.5, 0.0), (-2.5, 0.0), (0.0, 2.5), (0.0, -2.5)], axis=0) * [
                1.0,
                1.0,
            ]
            axis = 1 if dx != 0 else 0
            b.place(
                "beach chair",
                u[0] + dx + (0.5 * np.sign(dx)),
                u[1] + dy + 0.5 * np.sign(dy),
                axis,
                ("sand",),
                margin=0.0,
            )
    b.scatter(
        int(rng.integers(2, 6)),
        30,
        lambda: (rng.uniform(3, W - 3), rng.uniform(sand_y0, sand_y1)),
        lambda x, y: b.place("beach chair", b.snap(x), b.snap(y), 1, ("sand",), margin=1.0),
    )
    # promenade traffic and furniture
    _road_traffic(b, [], [y_p - 10.0], 10.0, p_parked=0.45, n_buses=int(rng.integers(1, 3)))
    t = rng.uniform(3.0, 10.0)
    while t < W - 3.0:
        b.place("lamp post", t, y_p - 4.5, 0, ("sidewalk",))
        if rng.random() < 0.5:
            b.place("bench", t + 4.0, y_p - 1.0, 0, ("sidewalk",), margin=0.5)
        t += rng.uniform(15.0, 22.0)
    # land behind the promenade: buildings, houses, trees, maybe a plaza
    land_y1 = y_p - 21.0
    if land_y1 > 4.0:
        b.paint_rect(0.0, 0.0, W, y_p - 18.0, "grass")
    if land_y1 > 24.0:
        n_build = int(rng.integers(4, 9) * W / 256.0) + 1
        b.scatter(
            n_build,
            40,
            lambda: (
                rng.uniform(10, W - 10),
                rng.uniform(12.0, land_y1 - 8.0),
                rng.uniform(14.0, 30.0),
                rng.uniform(12.0, 22.0),
            ),
            lambda x, y, w, d: b.box(
                "building",
                x - w / 2,
                max(y - d / 2, 2.0),
                x + w / 2,
                min(y + d / 2, land_y1),
                b.building_height(10.0, 35.0),
                ("grass",),
                margin=3.0,
            ),
        )
        n_house = int(rng.integers(5, 12) * W / 256.0)
        b.scatter(
            n_house,
            6 * n_house + 1,
            lambda: (
                rng.uniform(8, W - 8),
                rng.uniform(8.0, land_y1 - 6.0),
                rng.uniform(8.0, 12.0),
                rng.uniform(8.0, 11.0),
                rng.uniform(5.0, 7.0),
            ),
            lambda x, y, w, d, h: b.place(
                "house",
                b.snap(x),
                b.snap(y),
                0,
                ("grass",),
                margin=2.0,
                parts=_house_parts(w, d, h),
            ),
        )
        if rng.random() < 0.6 and land_y1 > 26.0:
            b.scatter(
                1,
                10,
                lambda: (rng.uniform(12.0, W - 12.0),),
                lambda x: _plaza_if_free(b, x - 11.0, land_y1 - 22.0, x + 11.0, land_y1),
            )
    if land_y1 > 4.0:
        b.scatter(
            int(rng.integers(20, 40) * W / 256.0) + 2,
            120,
            lambda: (rng.uniform(2, W - 2), rng.uniform(2.0, land_y1)),
            lambda x, y: b.tree(x, y, ("grass",)),
        )


def _plaza_if_free(b: Builder, x0, y0, x1, y1) -> bool:
    i0, i1 = b.span(x0, x1)
    j0, j1 = b.span(y0, y1)
    if i0 < 0 or j0 < 0 or i1 > b.X or j1 > b.Y or b.vol[i0:i1, j0:j1].any():
        return False
    _plaza(b, x0, y0, x1, y1, trees=False)
    return True


STYLE_FNS = {
    "downtown": _downtown,
    "residential": _residential,
    "park": _park,
    "waterfront": _waterfront,
}
"""Style name -> the function that lays out that style's world on a fresh `Builder`."""
