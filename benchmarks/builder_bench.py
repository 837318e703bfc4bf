"""Where the task builder's seconds go: training scenes, their tasks and their offline maps.

    python -m benchmarks.builder_bench                        # 6 training scenes x 10 tasks
    python -m benchmarks.builder_bench --scenes 3 --tasks 5 --out benchmarks/results/...

Builds a training-only split of the default tier (`sim.tasks.tiers`: its rules and styles, no
evaluation tasks) one scene after another in this process, under cProfile, then flies the
split's offline maps (`sim.offline`). A warm-up build of one task comes first, so that the
table holds no compiles (the warm-up's time is reported apart). The stages are the cumulative
time of the functions that do them; "other sampling" is what the sampling loop spends outside
them. Writes runs/benchmarks/builder-<device>.json (or --out) and prints a table last.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import time
from pathlib import Path

import numpy as np

from apex_jax.core.config import doc_summary
from apex_jax.experiments.benchmarking import provenance, result_path
from apex_jax.sim import offline, render
from apex_jax.sim.tasks import make_dataset
from apex_jax.sim.tasks.tiers import DEFAULT_TIER, TIERS

# (stage, file suffix, function name): the cumulative time of these functions, none nested in
# another of the list (a stage may name a function of an earlier version of the code too, so
# that the same script measures before and after a change).
STAGES = (
    ("scene painting", "sim/scenes/generate.py", "build_scene"),
    ("render structure", "sim/render.py", "build_accel"),
    ("geodesic fields", "sim/geodesic.py", "__init__"),
    ("geodesic fields", "sim/geodesic.py", "field"),
    ("describable goals", "sim/tasks/goals.py", "describable_goals"),
    ("describable goals", "sim/tasks/goals.py", "context_of"),
    ("start renders (goal speck, landmark)", "sim/tasks/sampling.py", "_start_pixels"),
    ("start renders (goal speck, landmark)", "sim/tasks/sampling.py", "_start_views"),
    ("route certification", "sim/tasks/sampling.py", "certified_route"),
    ("distractor checks", "sim/tasks/sampling.py", "_distractors_in_map"),
    ("clearance checks", "sim/tasks/sampling.py", "is_clear"),
)
SAMPLING = ("sim/tasks/sampling.py", "sample_tasks")
LATTICE = ("sim/oracle.py", "lattice_routes")


def _cumulative(stats: pstats.Stats, suffix: str, name: str) -> float:
    return sum(
        row[3]
        for (file, _, function), row in stats.stats.items()  # pyright: ignore[reportAttributeAccessIssue]
        if function == name and file.replace(os.sep, "/").endswith(suffix)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=doc_summary(__doc__))
    parser.add_argument("--tier", default=DEFAULT_TIER, choices=tuple(TIERS))
    parser.add_argument("--scenes", type=int, default=6, help="training scenes (styles cycle)")
    parser.add_argument("--tasks", type=int, default=10, help="tasks asked of each scene")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    tier = TIERS[args.tier]
    params = render.RenderParams()

    def build(scenes: int, tasks: int):
        return make_dataset(
            args.seed,
            num_train_scenes=scenes,
            tasks_per_train_scene=tasks,
            num_unseen_scenes=0,
            num_seen_eval_scenes=0,
            config=tier.config,
            styles=tier.styles,
            params=params,
            fixed_eval=tier.fixed_eval,
        )

    start = time.perf_counter()
    build(1, 1)
    warm_up_s = time.perf_counter() - start

    profile = cProfile.Profile()
    start = time.perf_counter()
    profile.enable()
    dataset = build(args.scenes, args.tasks)
    profile.disable()
    build_s = time.perf_counter() - start
    stats = pstats.Stats(profile)
    stages: dict[str, float] = {}
    for stage, suffix, name in STAGES:
        stages[stage] = stages.get(stage, 0.0) + _cumulative(stats, suffix, name)
    lattice = _cumulative(stats, *LATTICE)
    stages["route certification"] -= lattice
    stages = {
        **{k: v for k, v in stages.items() if k != "route certification"},
        "route lattice search": lattice,
        "route end views": stages["route certification"],
    }
    inside_sampling = sum(
        v for k, v in stages.items() if k not in ("scene painting", "render structure")
    ) - _cumulative(stats, "sim/geodesic.py", "__init__")
    stages["other sampling"] = _cumulative(stats, *SAMPLING) - inside_sampling
    stages["rest of the build"] = build_s - sum(stages.values())

    tasks = dataset.train_tasks.num_tasks
    # Two flights: the second, of the same tasks, shows what the first spent compiling.
    flights = []
    for _ in range(2):
        start = time.perf_counter()
        attr = offline.build_offline_maps(dataset, "train")
        flights.append(time.perf_counter() - start)
    scene_bytes = {
        "labels": int(dataset.labels[0].nbytes),
        "instances": int(dataset.instances[0].nbytes),
        "render structure": int(np.prod(dataset.labels.shape[1:])) * render.ACCEL_CHANNELS,
    }
    per_scene = {k: v / args.scenes for k, v in stages.items()}
    result = provenance(
        tier=args.tier,
        scenes=args.scenes,
        tasks_asked_per_scene=args.tasks,
        tasks=tasks,
        seed=args.seed,
        cpu_count=os.cpu_count(),
        warm_up_s=warm_up_s,
        build_s=build_s,
        stages_s=stages,
        stages_per_scene_s=per_scene,
        build_per_task_s=build_s / max(tasks, 1),
        offline_first_s=flights[0],
        offline_second_s=flights[1],
        offline_per_task_s=flights[1] / max(tasks, 1),
        per_task_s=(build_s + flights[1]) / max(tasks, 1),
        bytes_per_scene=scene_bytes,
        bytes_per_task_offline_map=int(attr[0].nbytes) if tasks else 0,
    )
    out = args.out or result_path("builder")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"\n{result['device']}  {os.cpu_count()} cores  {args.tier}: {args.scenes} scenes, "
        f"{tasks} tasks ({args.tasks} asked a scene)  -> {out}"
    )
    print(f"{'stage':<40}{'s':>9}{'s/scene':>9}")
    for stage, seconds in stages.items():
        print(f"{stage:<40}{seconds:9.1f}{per_scene[stage]:9.2f}")
    print(f"{'build (profiled)':<40}{build_s:9.1f}{build_s / args.scenes:9.2f}")
    print(f"offline maps: {flights[1]:.1f} s ({flights[0]:.1f} s with the compile)")
    print(
        f"per training task: {build_s / max(tasks, 1):.2f} s of build + "
        f"{flights[1] / max(tasks, 1):.2f} s of offline map = {result['per_task_s']:.2f} s"
    )


if __name__ == "__main__":
    main()
