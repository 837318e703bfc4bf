"""Tasks (episodes), APEX's train / eval splits and the dataset directory.

A task names ONE goal instance (UAV-ON's instance-level instructions): its category (a target
class of `scenes.TARGETS`), the colour the simulator paints it in (`scenes.COLOURS`; 0 for an
uncoloured category) and its position. The text says both ("the red tent near a tree"); every
other instance of the category is a distractor, and success, NE, OSR and SPL refer to the goal
instance alone. A task also holds the start (metres, scene frame: x east, y north, z up, origin
at the scene's low corner) and start yaw (a multiple of pi / 2: APEX snaps headings to the
cardinal directions), the geodesic and Euclidean start-to-goal distances, the number of
distractors, and a certified route: APEX actions (`sim.oracle`) from the start to a pose from
which the goal is seen.

Sampling rules (`TaskConfig`), all deterministic from a seed:
- goal: an instance whose description identifies it: a coloured category's instance whose
  (category, colour) is unique in the scene, or the only instance of an uncoloured category;
- distance: the Euclidean start-to-goal distance is 20-60 m. APEX trained on 16.6-59 m (facts
  file), and on UAV-ON the random agent, which stops a few steps after its start, ends 31.6 m
  from the goal on average (paper Table 1): goals start roughly 30 m away, and the difficulty is
  finding and identifying the object, not the distance;
- hidden start: not one pixel of the goal instance appears in the four frames of a full turn at
  the start, rendered at the evaluation camera (256 x 256, FOV 90, 100 m; `view_camera`): the
  goal is behind buildings, trees or other objects from everywhere the UAV can look at the start;
- altitude 6-10 m above the ground, no occupied voxel centre within 3 m of the start, the
  episode's 200 x 200 x 50 m map region centred on the start lies inside the scene horizontally
  (x, y in [100, W - 100] m; small test scenes fall back to [edge_margin, W - edge_margin]) and
  holds the goal at least `goal_margin` metres from its sides;
- solvable: the geodesic distance is finite, a collision-free action sequence inside the map
  reaches a state within the success radius of the goal, and one of at most `route_budget`
  actions (100, APEX's training episode) reaches a pose from which the goal covers at least
  `min_view_fraction` of the evaluation frame and its pixel box spans at least `min_view_box`
  of the frame's width both ways (1.5 x the detector's smallest box, APEX's 20 of 512 px, so
  the last-mile grounding can accept it) (`route`);
- distinct: tasks that share a goal start at least `min_task_separation` (30 m) apart, and an
  evaluation task in a training scene differs from every training task there (another goal, or a
  start that far from every training start in the scene). Training tasks follow the same rules.

Splits (APEX): train = 9 scenes x 4 tasks; eval = 12 scenes x 10 tasks, the first 9 eval scenes
being the 9 training scenes ("seen") and the last 3 held-out scenes ("unseen"). Styles cycle
through `scenes.STYLES` over the scene index. `num_train_scenes` scales the training set.

Tiers (`tiers`): named rule sets and split sizes. "apex-v1" is the above; "apex-v2" (the default)
adds rules through `TaskConfig` (small goal categories, 50-100 m, distractors in the map region,
a landmark named in the description and in view at the start, at most a speck of the goal at
the start) and a fixed evaluation suite (`make_dataset(fixed_eval=True)`: drawn before the
training tasks, held-out scenes seeded apart, so the training split scales without moving it).

Dataset directory (`build_dataset` / `save_dataset` / `load_dataset`):
- `scenes.npz`: `labels` and `instances` uint8[S, X, Y, Z] (compressed);
- `tasks.json`: {"format_version", "tasks": [task dict, ...]} with every field of a task plus
  "id", "split" ("train" / "eval") and "seen";
- `meta.json`: format version, the scene spec, the class table, the task configuration, the
  seeds, per-scene style / seed / split, object centres and colours, the split scene lists.

Modules: `episodes` (TaskConfig, Task, TaskBatch), `goals` (describable goals, their context
and text), `sampling` (hidden starts, certified routes), `dataset` (splits, the directory),
`tiers` (the named suites).

CLI (`apex_jax.cli.tasks`): `python -m apex_jax.cli.tasks build DIR [--tier T] [--seed S]
[--workers N] ...`, `... info DIR` and `... stats DIR` (the difficulty report,
`apex_jax.experiments.difficulty`).
"""

from apex_jax.sim.tasks.dataset import (
    Dataset,
    SplitSizes,
    build_dataset,
    load_dataset,
    make_dataset,
    save_dataset,
    scene_seed,
)
from apex_jax.sim.tasks.episodes import (
    DEFAULT_SPEC,
    FORMAT_VERSION,
    Task,
    TaskBatch,
    TaskConfig,
    stack_tasks,
    unstack_tasks,
)
from apex_jax.sim.tasks.goals import Goal, describable_goals, describe
from apex_jax.sim.tasks.sampling import (
    SceneStack,
    certified_route,
    geodesic_ceiling,
    is_clear,
    sample_tasks,
    scene_stack,
    start_band,
)

__all__ = [
    "DEFAULT_SPEC",
    "FORMAT_VERSION",
    "Dataset",
    "Goal",
    "SceneStack",
    "SplitSizes",
    "Task",
    "TaskBatch",
    "TaskConfig",
    "build_dataset",
    "certified_route",
    "describable_goals",
    "describe",
    "geodesic_ceiling",
    "is_clear",
    "load_dataset",
    "make_dataset",
    "sample_tasks",
    "save_dataset",
    "scene_seed",
    "scene_stack",
    "stack_tasks",
    "start_band",
    "unstack_tasks",
]
