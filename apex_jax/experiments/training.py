"""The two-stage APEX training run around `ppo.make_train`: datasets, curriculum, logs, checkpoints.

`train(config, out_dir)` is what `train.py` calls. The jitted work is `make_train`'s pure
`update_many` (rollout + GAE + epochs, one `jit` per stage); this host loop only switches the
curriculum stage, draws the progress bar and writes metrics (`logs`: JSONL, CSV, TensorBoard
with `tensorboardX`) and saves atomic checkpoints. Layout of `out_dir`:

    config.json         the TrainConfig (and derived update counts) of the run
    checkpoint.npz      the whole TrainState + meta (stage, update, env steps, config)
    policy.npz          params + observation statistics only (what eval.py loads)
    metrics.jsonl/.csv  one row per update
    tb/                 TensorBoard events
    learning_curve.png  episode return and success rate over env steps, stage boundary marked
    train.lock          held (flock) by the run using the directory: a second one is refused

Faults (docs/reliability.md): every file is written whole or not at all (a temporary file
renamed over the old one; one a killed run left is deleted when the next takes the lock), so a
run killed at any point resumes from its last checkpoint; a learner whose loss or parameters
turn non-finite, and a checkpoint that cannot be written (disk full), stop the run with a
`TrainingError` and keep the last good checkpoint.

The curriculum follows the authors (their code): stage 1 trains exploration + safety
(no attraction, no success reward) for `stage1_steps`, stage 2 the full reward with alpha; the
observation normaliser carries over and the reward normaliser is reset (`curriculum`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh

from apex_jax.agent.policy import MAPS, PolicyConfig, apply_policy, init_policy, save_policy
from apex_jax.core import files
from apex_jax.core.config import diff, from_dict
from apex_jax.core.rewards import RewardParams
from apex_jax.experiments import curriculum
from apex_jax.experiments.logs import MetricsLog, ProgressBar
from apex_jax.ppo import checkpoint, sharding
from apex_jax.ppo.ppo import PPOConfig, TrainState, make_train, state_sharding
from apex_jax.sim.env import AerialObjectNav, EnvConfig
from apex_jax.sim.splits import open_env
from apex_jax.sim.tasks.tiers import DEFAULT_TIER, TIERS

__all__ = [
    "DEFAULT_DATASET",
    "QUICK_REWARD",
    "RUN_FILES",
    "compile_stage",
    "policy_config",
    "resumed_config",
    "train",
    "TrainConfig",
    "TrainingError",
]

DEFAULT_DATASET = TIERS[DEFAULT_TIER].directory
"""The default tier's dataset directory (`sim.tasks.tiers`), built there when missing."""

QUICK_REWARD = RewardParams(saturate_expl=True, attr_once=True, progress_weight=1.0)
"""The training reward of the default (CPU) budget: the paper's eq. 5-7 with bounded dense
terms (eq. 6 saturated, eq. 5 paid once per voxel) and 1 per metre gained on the goal. As
printed, eq. 6 grows more negative with every look and eq. 5 pays every look at an attractive
object, so a short run learns to crash early (an early -50 beats a long negative stream);
bounded, it learns to fly without crashing. The paper's reward:
`--no-saturate-expl --no-attr-once --progress-weight 0`."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: the root of its configuration tree (written to config.json, read back
    by `from_json`). Defaults are a small budget that finishes in minutes on a 2-core CPU; the
    paper's schedule is total_steps=1_000_000, stage1_steps=600_000.

    total_steps: env steps over both stages (rounded up to whole updates of num_envs x
    num_steps). stage1_steps: env steps of curriculum stage 1 (None: 60% of the total, the
    paper's 600k of 1M). seed: PRNG seed of the policy's initialisation, the environments and
    the learner. checkpoint_every: updates between checkpoints (and at the end).
    checkpoint_envs: checkpoints hold the whole state (True: a resumed run is bit-exact), or
    the learner only (False: parameters, Adam, normalisers, key and update count, a few MB
    instead of the env states' 208 kB an env, 852 MB at 4096 envs; a resumed run starts its
    environments afresh from the run's seed, so it is not bit-exact, but the checkpoint is
    quick to write and small enough to carry between machines). map_strides:
    conv strides of the attraction / exploration encoders; compute_dtype: the network's
    forward-pass dtype ("float32", or "bfloat16" on f32 master weights); fuse_maps: one
    vmapped encoder for the attraction and exploration maps; conv_impl: how the convolutions
    run ("auto", "xla" or "im2col") (all four: `agent.policy.PolicyConfig`). ppo:
    the learner's hyper-parameters (authors' PPO constants; 64 envs x 32 steps per update in
    minibatches of 64, SB3's batch size: 320 gradient steps per 2048 env steps; its num_updates
    is set to this run's total_updates). env: the training simulator
    (`sim.env.EnvConfig`, APEX's training setting); its reward_params are stage 2's full reward
    (alpha 0.2, the paper's best; `QUICK_REWARD`'s bounded terms and goal progress for this
    budget), stage 1 zeroes attraction, success and progress (`curriculum`).
    """

    total_steps: int = 16_384
    stage1_steps: int | None = None
    seed: int = 0
    checkpoint_every: int = 10
    checkpoint_envs: bool = True
    map_strides: tuple[int, ...] = PolicyConfig().map_strides
    compute_dtype: str = PolicyConfig().compute_dtype
    fuse_maps: bool = PolicyConfig().fuse_maps
    conv_impl: str = PolicyConfig().conv_impl
    ppo: PPOConfig = PPOConfig(num_envs=64, num_steps=32, num_minibatches=32)
    env: EnvConfig = EnvConfig(reward_params=QUICK_REWARD)

    def __post_init__(self):
        if not isinstance(self.total_steps, int) or self.total_steps < 1:
            raise ValueError(f"total_steps must be an integer >= 1, got {self.total_steps!r}")
        if self.stage1_steps is not None and not 0 <= self.stage1_steps <= self.total_steps:
            raise ValueError(
                f"stage1_steps must lie in [0, total_steps = {self.total_steps}], got "
                f"{self.stage1_steps}"
            )
        if self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be >= 1, got {self.checkpoint_every}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.stage1_updates >= self.total_updates and self.stage1_steps != self.total_steps:
            raise ValueError(
                f"total_steps {self.total_steps} leaves no update for curriculum stage 2 (stage 1"
                f" takes {self.stage1_updates} of {self.total_updates} updates of num_envs x "
                f"num_steps = {self.steps_per_update} env steps): raise total_steps to at least "
                f"{(self.stage1_updates + 1) * self.steps_per_update}, or set stage1_steps to "
                "total_steps for stage 1 alone"
            )
        PolicyConfig(**self.network)  # one stride per conv, a known dtype, or an error
        # The learner's horizon (LR annealing) is this run's length, whatever ppo says.
        object.__setattr__(
            self, "ppo", dataclasses.replace(self.ppo, num_updates=self.total_updates)
        )

    @property
    def network(self) -> dict:
        """The `agent.policy.PolicyConfig` fields this config sets (`policy_config`)."""
        return {
            "map_strides": tuple(self.map_strides),
            "compute_dtype": self.compute_dtype,
            "fuse_maps": self.fuse_maps,
            "conv_impl": self.conv_impl,
        }

    @property
    def steps_per_update(self) -> int:
        return self.ppo.num_envs * self.ppo.num_steps

    @property
    def stage1_updates(self) -> int:
        steps = round(0.6 * self.total_steps) if self.stage1_steps is None else self.stage1_steps
        return math.ceil(steps / self.steps_per_update)

    @property
    def total_updates(self) -> int:
        return max(math.ceil(self.total_steps / self.steps_per_update), self.stage1_updates)

    def stage_of(self, update: int) -> int:
        """Curriculum stage (1 or 2) of update number `update` (0-based)."""
        return 1 if update < self.stage1_updates else 2

    def to_json(self) -> dict:
        """The config as JSON values (tuples as lists, so it compares equal to a loaded one),
        with the derived update counts beside the fields."""
        return json.loads(
            json.dumps(
                {**dataclasses.asdict(self), **{key: getattr(self, key) for key in _DERIVED}}
            )
        )

    @classmethod
    def from_json(cls, data: dict, where: str = "config") -> TrainConfig:
        """The config `to_json` wrote (derived counts ignored; unknown fields a ValueError)."""
        return from_dict(cls, {k: v for k, v in data.items() if k not in _DERIVED}, where)


_DERIVED = ("stage1_updates", "total_updates")


class TrainingError(RuntimeError):
    """A run stopped by a fault it cannot train through: its learner diverged, or a checkpoint
    could not be written. The message names the update and the checkpoint kept on disk;
    `train.py` prints it as its one error line."""


RUN_FILES = (
    "config.json",
    "checkpoint.npz",
    "policy.npz",
    "metrics.jsonl",
    "metrics.csv",
    "tb",
    "learning_curve.png",
)
"""What `train` writes in a run directory (module docstring)."""

LOCK_FILE = "train.lock"
"""The run directory's lock file (`core.files.exclusive_lock`): one run at a time."""


def policy_config(env: AerialObjectNav, **network) -> PolicyConfig:
    """The paper's CNN policy sized for `env`'s observations and actions, with the other
    `PolicyConfig` fields given in `network` (`TrainConfig.network`: strides, dtype, fusion):
    the map encoders for the "maps" observation, the image encoder for "images"."""
    shapes = env.observation_size
    if "image" in shapes:
        inputs = {"image_shape": shapes["image"]}
    else:
        inputs = {f"{name}_shape": shapes[name] for name in MAPS}
    return PolicyConfig(
        state_size=shapes["state"][0], num_actions=env.action_size, **inputs, **network
    )


@functools.lru_cache(maxsize=8)
def compile_stage(ppo: PPOConfig, policy: PolicyConfig, mesh: Mesh | None = None):
    """(update, init): jit(env, state) -> (state, metrics) of one PPO update and
    jit(env, key) -> TrainState. The env is an argument, not a constant, so its scenes are not
    baked into the executable; the curriculum stage is an env leaf (`curriculum.stage_env`), so
    both stages share one executable (and runs of the same configs in one process share it).
    mesh: the devices the environments are split over (`ppo.sharding`; None: one device)."""

    def init_fn(key):
        return init_policy(key, policy)

    def apply_fn(params, obs):
        return apply_policy(params, obs, policy)

    def update(env, state):
        return make_train(ppo, env, init_fn, apply_fn, mesh).update_many(state, 1)

    def init(env, key):
        return make_train(ppo, env, init_fn, apply_fn, mesh).init(key)

    return jax.jit(update), jax.jit(init)


def _row(
    metrics: dict, update: int, stage: int, config: TrainConfig, wall: float, seconds: float
) -> dict:
    values = {name: float(np.asarray(value)[-1]) for name, value in metrics.items()}
    return {
        "update": update,
        "stage": stage,
        "env_steps": update * config.steps_per_update,
        "wall_s": wall,
        "sps": config.steps_per_update / seconds,
        **values,
    }


_SCHEDULE_KEYS = (
    "total_steps",
    "stage1_steps",
    "stage1_updates",
    "total_updates",
    "ppo.num_updates",
)  # the run's length, and what follows from it


def resumed_config(
    saved: dict, config: TrainConfig, where: str | Path = "checkpoint"
) -> TrainConfig:
    """The config a resumed run continues under. `config` itself when it is the saved one; with
    a larger total_steps and nothing else changed, the saved run extended (SB3's
    `reset_num_timesteps=False`): its stage-1 length is kept, stage 2 runs on to the new total.
    Any other difference is a ValueError naming the changed fields by their dotted paths."""
    new = config.to_json()
    if saved == new:
        return config
    others = [change for change in diff(saved, new) if change[0] not in _SCHEDULE_KEYS]
    if others or "stage1_updates" not in saved:
        fields = ", ".join(f"{path} (saved {a!r}, now {b!r})" for path, a, b in others)
        raise ValueError(
            f"{where}: saved with another config; resume needs the same flags "
            f"except a larger total_steps; changed: {fields or 'the saved config'}"
        )
    if config.total_steps < saved["total_steps"]:
        raise ValueError(
            f"{where}: total_steps {config.total_steps} is below the saved run's "
            f"{saved['total_steps']}; resume can only extend a run"
        )
    stage1_steps = saved["stage1_updates"] * config.steps_per_update
    if (
        config.stage1_steps is not None
        and math.ceil(config.stage1_steps / config.steps_per_update) != saved["stage1_updates"]
    ):
        raise ValueError(
            f"{where}: stage1_steps {config.stage1_steps} moves the saved run's "
            f"stage switch ({stage1_steps} steps)"
        )
    return dataclasses.replace(config, stage1_steps=min(stage1_steps, config.total_steps))


_WRITTEN = ("config.json", "checkpoint.npz", "policy.npz", "metrics.jsonl", "metrics.csv")
"""The run files written through a temporary file (`core.files.write_atomic` and
`ppo.checkpoint.save`), whose leftovers a new run deletes."""


def _check_config_file(path: Path) -> None:
    """A resumed run rewrites config.json: refuse one that is not a run's config (a ValueError
    naming it) rather than overwrite what may be the only record of a damaged run."""
    if not path.is_file():
        return
    try:
        TrainConfig.from_json(json.loads(path.read_text()), str(path))
    except (ValueError, TypeError, RecursionError) as error:  # also a JSONDecodeError
        raise ValueError(
            f"{path}: not a readable run config ({' '.join(str(error).split())[:200]}); the "
            "checkpoint holds the run's config: move the file away to resume from it"
        ) from error


_ENV_FIELDS = ("env_state", "episode_return", "episode_length")
"""The `TrainState` fields a learner-only checkpoint leaves out: the envs and their episodes."""


def _checkpointed(state, config: TrainConfig):
    """The part of a `TrainState` that checkpoints hold: all of it, or (config.checkpoint_envs
    False) all but `_ENV_FIELDS`."""
    if config.checkpoint_envs:
        return state
    return state._replace(**dict.fromkeys(_ENV_FIELDS, ()))


def _save_run(
    out_dir: Path,
    state,
    policy: PolicyConfig,
    config: TrainConfig,
    meta: dict,
    writer: bool,
    saver: checkpoint.BackgroundWriter,
    kept: int | None,
) -> None:
    """policy.npz and checkpoint.npz (`_checkpointed`, whole arrays), written by `saver` in the
    background from a host copy of the state; in a multi-process run every process gathers its
    shards and the writer alone writes. The policy goes first, so that a failed write leaves
    checkpoint.npz at `kept` (the update of the checkpoint before), as the `TrainingError` it
    raises then says."""
    state = _checkpointed(state, config)
    if jax.process_count() > 1:
        state = multihost_utils.process_allgather(state, tiled=True)
    if not writer:
        return
    host = jax.device_get(state)

    def write() -> None:
        try:
            save_policy(
                out_dir / "policy.npz",
                host.params,
                host.obs_stats,
                policy,
                config.ppo.normalize_obs,
                update=int(host.update),
                config=config.to_json(),
            )
            checkpoint.save(out_dir / "checkpoint.npz", host, {**meta, "config": config.to_json()})
        except OSError as error:  # disk full, permissions: nothing to retry here
            held = "no checkpoint" if kept is None else f"the checkpoint of update {kept}"
            raise TrainingError(
                f"{out_dir}: writing the checkpoint of update {meta['update']} failed "
                f"({error}); checkpoint.npz holds {held}: free the space and pass --resume"
            ) from error

    saver.submit(write)


def _non_finite(row: dict, state) -> list[str]:
    """The names of the update's metrics, and of the learner's parts (parameters, Adam
    moments), that hold NaN or inf."""
    bad = [name for name, value in row.items() if not math.isfinite(value)]
    finite = _all_finite({"parameters": state.params, "Adam moments": state.opt})
    return bad + [name for name, ok in finite.items() if not bool(ok)]


@jax.jit
def _all_finite(trees: dict) -> dict:
    """Per tree of `trees`: whether every element of every leaf is finite (bool[])."""
    return {
        name: jax.numpy.all(
            jax.numpy.stack([jax.numpy.isfinite(x).all() for x in jax.tree.leaves(tree)])
        )
        for name, tree in trees.items()
    }


def train(
    config: TrainConfig,
    out_dir,
    dataset_dir=DEFAULT_DATASET,
    resume: bool = False,
    progress: bool = True,
    log: Callable = print,
    until_update: int | None = None,
    overwrite: bool = False,
    devices: int | None = 1,
    stop_at: float | None = None,
) -> tuple[TrainState, list[dict]]:
    """Run (or with `resume`, continue) the two-stage schedule; returns (final state, rows).

    The env is `config.env` on the train split of `dataset_dir` (built there first when
    missing: `sim.splits.open_env`). A resumed run continues bit-exactly (same update sequence,
    RNG and stage switch) where the checkpoint left off; with a larger `total_steps` it extends
    the run (`resumed_config`). Any other change is refused (ValueError) before anything
    compiles. until_update: stop after this update with a checkpoint (a time-sliced job), to be
    continued with resume=True; stop_at: likewise, after the first update that ends past this
    `time.monotonic()` instant. A directory that already holds a run is refused (FileExistsError)
    unless `resume` continues it or `overwrite` deletes it first (its `RUN_FILES`).
    devices: how many of `jax.devices()` the environments are split over (`ppo.sharding`; None:
    all; one global batch, so the run is the same up to reduction order; config.ppo.num_envs
    must divide by it). Checkpoints hold whole arrays, so a run resumes on any device count. In a
    multi-process run (`jax.distributed.initialize` first) every process calls this and process
    0 writes the files.

    The writing process holds the directory's `LOCK_FILE` for the whole run: a second run on it
    meanwhile is refused (`core.files.InUseError`), while one that a kill ended holds nothing.
    A learner whose metrics or parameters turn NaN or inf, and a checkpoint write that fails,
    raise `TrainingError` with the last good checkpoint kept; a corrupt checkpoint.npz or
    config.json to resume from is a ValueError naming it, raised before anything is written.
    """
    out_dir = Path(out_dir)
    writer = jax.process_index() == 0
    if resume and not (out_dir / "checkpoint.npz").is_file():
        raise FileNotFoundError(f"{out_dir / 'checkpoint.npz'}: nothing to resume")
    lock = (
        files.exclusive_lock(out_dir / LOCK_FILE, f"run directory {out_dir}")
        if writer
        else contextlib.nullcontext()
    )
    with lock:
        return _train(
            config,
            out_dir,
            dataset_dir,
            resume,
            progress,
            log,
            until_update,
            overwrite,
            devices,
            stop_at,
            writer,
        )


def _train(
    config: TrainConfig,
    out_dir: Path,
    dataset_dir,
    resume: bool,
    progress: bool,
    log: Callable,
    until_update: int | None,
    overwrite: bool,
    devices: int | None,
    stop_at: float | None,
    writer: bool,
) -> tuple[TrainState, list[dict]]:
    """`train`'s run, in a directory this process has locked (when it writes)."""
    ckpt_path = out_dir / "checkpoint.npz"
    if writer:  # no other writer runs here: what a killed one left half-written goes
        stale = [
            leftover
            for name in _WRITTEN
            for leftover in files.remove_stale_temporaries(out_dir / name)
        ]
        if stale:
            log(f"removed what a killed run left half-written: {', '.join(p.name for p in stale)}")
    existing = [name for name in RUN_FILES if (out_dir / name).exists()]
    if existing and not resume:
        if not overwrite:
            raise FileExistsError(
                f"{out_dir} already holds a run ({', '.join(existing)}): pass --resume to "
                "continue it or --overwrite to replace it"
            )
        for name in existing if writer else ():
            if (out_dir / name).is_dir():
                shutil.rmtree(out_dir / name)
            else:
                (out_dir / name).unlink()
    if jax.process_count() > 1:  # every process has looked before the first one writes
        multihost_utils.sync_global_devices("apex_jax: run directory checked")
    out_dir.mkdir(parents=True, exist_ok=True)
    if resume:
        config = resumed_config(
            checkpoint.read_meta(ckpt_path).get("config") or {}, config, ckpt_path
        )
        _check_config_file(out_dir / "config.json")
    mesh = None
    if devices != 1 or jax.process_count() > 1:
        mesh = sharding.device_mesh(devices)
        sharding.check_envs(config.ppo.num_envs, mesh)
    full_env = open_env(dataset_dir, "train", config.env, build=True, log=log)
    envs = {stage: curriculum.stage_env(full_env, stage) for stage in (1, 2)}
    policy = policy_config(full_env, **config.network)
    update_fn, init = compile_stage(config.ppo, policy, mesh)

    state = init(envs[1], jax.random.PRNGKey(config.seed))
    stage = 1
    if resume:
        saved, meta = checkpoint.load(ckpt_path, _checkpointed(state, config))
        if not config.checkpoint_envs:  # the environments start afresh
            saved = saved._replace(**{name: getattr(state, name) for name in _ENV_FIELDS})
        state = saved
        if mesh is not None:
            state = jax.device_put(state, state_sharding(state, mesh))
        stage = int(meta["stage"])
        log(f"resuming at update {int(state.update)} (stage {stage})")
    if writer:
        text = json.dumps(config.to_json(), indent=2) + "\n"
        files.write_atomic(out_dir / "config.json", lambda handle: handle.write(text), "w")

    metrics_log = MetricsLog(out_dir, resume, files=writer, upto=int(state.update))
    bar = ProgressBar(config.total_updates * config.steps_per_update, progress and writer)
    wall = metrics_log.rows[-1]["wall_s"] if metrics_log.rows else 0.0
    saver = checkpoint.BackgroundWriter()  # the next updates run while a checkpoint is written
    held = int(state.update) if resume else None  # the update checkpoint.npz holds
    try:
        last = (
            config.total_updates
            if until_update is None
            else min(until_update, config.total_updates)
        )
        compiled = False
        while (update := int(state.update)) < last:
            if config.stage_of(update) == 2 and stage == 1:
                state, stage = curriculum.begin_stage_two(state), 2
            if not compiled:
                compiled = True
                log(
                    "compiling the PPO update, one for both curriculum stages (about 10 s on a "
                    "2-core CPU, less with a warm compilation cache; the first update includes "
                    "it) ..."
                )
            start = time.perf_counter()
            state, metrics = jax.block_until_ready(update_fn(envs[stage], state))
            seconds = time.perf_counter() - start
            wall += seconds
            row = _row(metrics, update + 1, stage, config, wall, seconds)
            bad = _non_finite(row, state)
            if bad:  # before anything of this update is written
                kept = "no checkpoint" if held is None else f"the checkpoint of update {held}"
                raise TrainingError(
                    f"the learner diverged at update {update + 1}: {', '.join(bad)} not finite "
                    f"(ppo.lr {config.ppo.lr} too high?); {ckpt_path} holds {kept}"
                )
            metrics_log.write(row)
            bar.show(row["env_steps"], row)
            if stop_at is not None and time.monotonic() >= stop_at:
                last = update + 1  # out of time: checkpoint this update and stop
            if (update + 1) % config.checkpoint_every == 0 or update + 1 == last:
                _save_run(
                    out_dir,
                    state,
                    policy,
                    config,
                    {"stage": stage, "update": update + 1, "env_steps": row["env_steps"]},
                    writer,
                    saver,
                    held,
                )
                held = update + 1
        saver.wait()  # the last checkpoint is on disk before train returns
    finally:
        saver.close()
        bar.close()
        metrics_log.close()
    if metrics_log.rows and writer:
        from apex_jax.experiments.viz import plot_learning_curve

        plot_learning_curve(metrics_log.rows, out_dir / "learning_curve.png")
    return state, metrics_log.rows
