"""Write the example scene of docs/scenes.md: a town square as a GLB mesh and its name map.

    python examples/plaza/make_plaza.py            # writes plaza.glb and plaza.json beside it

A 200 x 200 m square made of primitives (trimesh): a paved plaza with a fountain, a road around
it, blocks of buildings on two sides, lawns with trees, a playground with a sandbox, benches and
picnic tables (a few in colours no other of their kind has, so that a description can name
them), lamp posts. The mesh is written in glTF's convention (y up, metres), one node per object,
named so that the name map (plaza.json) gives each a class and, where it says, a colour. The
layout is fixed (a seeded generator places the trees and lamp posts): the committed files are
what this script writes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent

NAME_MAP = {
    "classes": {
        "ground_lawn*": "grass",
        "ground_plaza*": "plaza",
        "ground_road*": "road",
        "ground_sand*": "sand",
        "building*": "building",
        "fountain*": "fountain",
        "playground*": "playground",
        "sandbox*": "sandbox",
        "bench*": "bench",
        "picnic_table*": "picnic table",
        "tree*": "tree",
        "lamp*": "lamp post",
    },
    "colours": {f"*_{c}": c for c in ("red", "blue", "yellow", "green", "grey", "black")},
    "ground": "grass",
}


def _box(size, centre):
    return trimesh.creation.box(extents=size).apply_translation(centre)


def _tree(x, y, rng):
    trunk = rng.uniform(2.5, 3.5)
    radius = rng.uniform(2.2, 3.5)
    return trimesh.util.concatenate(
        [
            trimesh.creation.cylinder(radius=0.25, height=trunk, sections=8).apply_translation(
                (x, y, trunk / 2)
            ),
            trimesh.creation.icosphere(subdivisions=1, radius=radius).apply_translation(
                (x, y, trunk + radius * 0.8)
            ),
        ]
    )


def _fountain(x, y):
    return trimesh.util.concatenate(
        [
            trimesh.creation.cylinder(radius=3.0, height=0.8, sections=16).apply_translation(
                (x, y, 0.4)
            ),
            trimesh.creation.cylinder(radius=0.5, height=2.2, sections=8).apply_translation(
                (x, y, 1.9)
            ),
        ]
    )


def _playground(x, y):
    posts = [_box((0.4, 0.4, 3.0), (x + dx, y + dy, 1.5)) for dx in (-3, 3) for dy in (-2, 2)]
    return trimesh.util.concatenate(
        [*posts, _box((6.4, 4.4, 0.4), (x, y, 3.0)), _box((1.0, 5.0, 1.2), (x + 5, y, 0.6))]
    )


def objects() -> list[tuple[str, trimesh.Trimesh]]:
    """(node name, mesh) of every object, z up, metres (the square spans [0, 200]^2)."""
    rng = np.random.default_rng(7)
    out = [
        ("ground_lawn", _box((200, 200, 0.3), (100, 100, -0.15))),
        ("ground_plaza", _box((80, 80, 0.3), (100, 100, -0.15))),
    ]
    for k, (cx, cy, sx, sy) in enumerate(
        [(100, 53, 96, 8), (100, 147, 96, 8), (53, 100, 8, 86), (147, 100, 8, 86)]
    ):
        out.append((f"ground_road_{k}", _box((sx, sy, 0.3), (cx, cy, -0.15))))
    out.append(("ground_sand", _box((24, 20, 0.3), (170, 30, -0.15))))
    out.append(("fountain", _fountain(100, 100)))
    # blocks of buildings on the west and north sides
    for k, (x, y, w, d, h) in enumerate(
        [
            (20, 60, 24, 30, 18),
            (20, 105, 24, 26, 24),
            (20, 150, 24, 30, 15),
            (65, 180, 30, 22, 20),
            (110, 182, 26, 20, 28),
            (155, 180, 30, 22, 16),
            (125, 125, 12, 10, 9),
            (78, 78, 10, 12, 7),
        ]
    ):
        out.append((f"building_{k:02d}", _box((w, d, h), (x, y, h / 2))))
    out.append(("playground", _playground(165, 32)))
    out.append(("sandbox_blue", _box((3.0, 3.0, 0.4), (176, 22, 0.2))))
    out.append(("sandbox_yellow", _box((3.0, 3.0, 0.4), (120, 30, 0.2))))
    out.append(("sandbox_yellow_2", _box((3.0, 3.0, 0.4), (150, 70, 0.2))))
    benches = [
        (93, 108, 0, "red"),
        (107, 92, 0, "green"),
        (92, 92, 1, "green"),
        (108, 108, 1, "black"),
        (158, 20, 0, "yellow"),
        (175, 42, 1, "grey"),
        (130, 60, 0, "green"),
        (70, 130, 1, "grey"),
        (125, 150, 0, "black"),
        (85, 65, 1, "green"),
    ]
    for k, (x, y, turned, colour) in enumerate(benches):
        size = (0.7, 2.0, 0.9) if turned else (2.0, 0.7, 0.9)
        out.append((f"bench_{k:02d}_{colour}", _box(size, (x, y, 0.45))))
    for k, (x, y, colour) in enumerate(
        [(180, 55, "red"), (140, 20, "grey"), (60, 40, "green"), (115, 75, "grey")]
    ):
        out.append((f"picnic_table_{k:02d}_{colour}", _box((2.0, 2.0, 0.8), (x, y, 0.4))))
    placed = 0
    while placed < 36:
        x, y = rng.uniform(5, 195, 2)
        on_plaza = abs(x - 100) < 44 and abs(y - 100) < 44
        in_block = (x < 35 and 40 < y < 170) or (y > 165 and 45 < x < 175)
        if on_plaza or in_block:
            continue
        out.append((f"tree_{placed:02d}", _tree(x, y, rng)))
        placed += 1
    for k, (x, y) in enumerate([(100 + dx, 57) for dx in (-40, -15, 15, 40)]):
        lamp = trimesh.creation.cylinder(radius=0.15, height=5.0, sections=6)
        out.append((f"lamp_{k:02d}", lamp.apply_translation((x, y, 2.5))))
    return out


def write(folder: Path = HERE) -> tuple[Path, Path]:
    """Write plaza.glb (y up) and plaza.json into `folder`; returns their paths."""
    scene = trimesh.Scene()
    for name, mesh in objects():
        mesh = mesh.copy()
        x, y, z = mesh.vertices.T
        mesh.vertices = np.stack([x, z, -y], axis=1)  # z up -> glTF's y up (a rotation)
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    glb, names = folder / "plaza.glb", folder / "plaza.json"
    scene.export(str(glb))
    names.write_text(json.dumps(NAME_MAP, indent=1) + "\n")
    return glb, names


if __name__ == "__main__":
    for path in write():
        print(f"wrote {path} ({path.stat().st_size} bytes)")
