"""The command lines' shared parts: a training run's flags (`train.py`, and the benchmarks that
train) made from the `TrainConfig` tree's fields (`core.config.add_flags`), so no default is
copied here; and the argument types and shared flags of the evaluation CLIs (`eval.py`,
`agent.run`, `benchmarks/async_bench.py`)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
from pathlib import Path

import jax

from apex_jax.agent.perception import Latency
from apex_jax.agent.policy import COMPUTE_DTYPES
from apex_jax.core.config import Parser, add_flags, flag_name, parse_flags, replace_path
from apex_jax.core.geometry import DETECTOR_CAMERA, EVAL_CAMERA, TRAIN_CAMERA, Camera
from apex_jax.core.raycast import BACKENDS
from apex_jax.core.rewards import RewardParams
from apex_jax.experiments.evaluation import PROTOCOLS, EvalConfig
from apex_jax.experiments.training import DEFAULT_DATASET, TrainConfig
from apex_jax.ppo.nn import CONV_IMPLS
from apex_jax.sim.env import OBSERVATIONS, keep_scene_accel

__all__ = [
    "COMPILE_CACHE",
    "CPU_FRAMES",
    "TRAIN_FLAGS",
    "add_compile_cache_flag",
    "add_dataset_flag",
    "add_runtime_flags",
    "eval_config",
    "frame_side",
    "latency_of",
    "parse_train_args",
    "positive_int",
    "seconds",
    "train_parser",
    "use_compile_cache",
    "user_error",
]

TRAIN_FLAGS = (
    "ppo.num_envs",
    "ppo.num_steps",
    "total_steps",
    "stage1_steps",
    "env.reward_params.alpha",
    "env.reward_params.saturate_expl",
    "env.reward_params.attr_once",
    "env.reward_params.progress_weight",
    "ppo.num_epochs",
    "ppo.num_minibatches",
    "ppo.lr",
    "ppo.anneal_lr",
    "ppo.entropy_coef",
    "map_strides",
    "compute_dtype",
    "fuse_maps",
    "conv_impl",
    "seed",
    "env.backend",
    "env.observation",
    "env.map_dtype",
    "checkpoint_every",
    "checkpoint_envs",
)
"""The `TrainConfig` fields the command line sets (dotted paths; the flag is the last name)."""


COMPILE_CACHE = Path(os.environ.get("APEX_JAX_COMPILE_CACHE", "~/.cache/apex_jax/jax")).expanduser()
"""JAX's persistent compilation cache of `train.py` and `eval.py` (env APEX_JAX_COMPILE_CACHE
overrides it): a second run of the same shapes loads its executables instead of compiling."""


ACCEL_CACHE = Path(os.environ.get("APEX_JAX_ACCEL_CACHE", "~/.cache/apex_jax/accel")).expanduser()
"""Where train.py and eval.py keep the scenes' render structures (`render.build_accel`, about
1 s a scene to build on one core, the scenes in parallel; env APEX_JAX_ACCEL_CACHE overrides
it; --no-compile-cache turns it off with the compilation cache)."""


def add_dataset_flag(parser: argparse.ArgumentParser) -> None:
    """--dataset DIR (default: the default tier's directory), built there if missing."""
    parser.add_argument(
        "--dataset",
        type=Path,
        default=DEFAULT_DATASET,
        help=f"dataset directory, built there if missing (default: {DEFAULT_DATASET})",
    )


def add_compile_cache_flag(parser: argparse.ArgumentParser) -> None:
    """--compile-cache DIR (default COMPILE_CACHE) and --no-compile-cache."""
    parser.add_argument(
        "--compile-cache",
        type=Path,
        default=COMPILE_CACHE,
        help=f"JAX's persistent compilation cache (default: {COMPILE_CACHE})",
    )
    parser.add_argument(
        "--no-compile-cache", action="store_true", help="compile everything anew, cache nothing"
    )


def use_compile_cache(args: argparse.Namespace) -> None:
    """Turn JAX's persistent compilation cache on in args.compile_cache unless
    args.no_compile_cache (every executable that took over a second to compile is kept), and
    with it the files of the scenes' render structures (`sim.env.keep_scene_accel`, in
    ACCEL_CACHE) and Warp's compiled kernels, in args.compile_cache / "warp" (unless
    WARP_CACHE_PATH names another place): one folder holds every compiled kernel of a run, so
    clearing it makes the next process start cold. Call it before any Warp kernel is loaded
    (the backends initialise Warp when first imported)."""
    if args.no_compile_cache:
        return
    os.environ.setdefault("WARP_CACHE_PATH", str(Path(args.compile_cache) / "warp"))
    jax.config.update("jax_compilation_cache_dir", str(args.compile_cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    keep_scene_accel(ACCEL_CACHE)


def positive_int(name: str, minimum: int = 1):
    """An argparse type: an int >= minimum, else an error naming `name`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be >= {minimum}, got {value}")
        return value

    return parse


def frame_side(text: str) -> int:
    """An argparse type: a square frame's side in pixels, 0 (none) or >= 8."""
    value = positive_int("the frame side", 0)(text)
    if 0 < value < 8:
        raise argparse.ArgumentTypeError(f"the frame side must be 0 or >= 8 pixels, got {value}")
    return value


def eval_config(args: argparse.Namespace) -> EvalConfig:
    """The `EvalConfig` of an evaluation command line's --max-steps, --camera,
    --detector-camera (square frames with EVAL_CAMERA's FOV and range; 0: no detector frame)
    and, where it has one, --protocol (`evaluation.PROTOCOLS`: its action set and success
    radius)."""

    def camera(side):
        return dataclasses.replace(EVAL_CAMERA, width=side, height=side)

    detector: Camera | None = camera(args.detector_camera) if args.detector_camera else None
    protocol = PROTOCOLS[getattr(args, "protocol", "apex")]
    return EvalConfig(
        max_steps=args.max_steps,
        camera=camera(args.camera),
        detector_camera=detector,
        action_set=protocol["action_set"],
        success_radius=protocol["success_radius"],
    )


def seconds(text: str) -> float:
    """An argparse type: a finite number of seconds >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"seconds must be a finite number >= 0, got {text!r}")
    return value


CPU_FRAMES = (TRAIN_CAMERA.width, EVAL_CAMERA.width)
"""(mapping, grounding) frame sides of a run sized for the CPU: the training camera's and the
evaluation camera's, where APEX evaluates at the evaluation and the detector cameras'."""


def add_runtime_flags(
    parser: argparse.ArgumentParser, max_steps: int, clock: float, latency: Latency = Latency()
) -> None:
    """The flags of a runtime flight (`agent.run`, `benchmarks/async_bench.py`): --max-steps,
    --camera and --detector-camera (`CPU_FRAMES`) as `eval_config` reads them, the oracle's
    --describe-s / --segment-s / --detect-s (modelled seconds, `latency`'s), --clock (wall
    seconds per modelled second) and --greedy. `latency_of(args)` reads the latencies back."""
    parser.add_argument(
        "--max-steps",
        type=positive_int("--max-steps"),
        default=max_steps,
        help=f"decisions per episode (default {max_steps})",
    )
    mapping, grounding = CPU_FRAMES
    parser.add_argument(
        "--camera",
        type=frame_side,
        default=mapping,
        help=f"mapping frame side (APEX: {EVAL_CAMERA.width}; default {mapping})",
    )
    parser.add_argument(
        "--detector-camera",
        type=frame_side,
        default=grounding,
        help=f"grounding frame side (APEX: {DETECTOR_CAMERA.width}; 0: the mapping frame; "
        f"default {grounding})",
    )
    for role in ("describe", "segment", "detect"):
        default = getattr(latency, f"{role}_s")
        parser.add_argument(
            f"--{role}-s",
            type=seconds,
            default=default,
            help=f"modelled seconds of one {role} call (default {default})",
        )
    parser.add_argument(
        "--clock",
        type=seconds,
        default=clock,
        help=f"wall seconds per modelled second (default {clock})",
    )
    parser.add_argument("--greedy", action="store_true", help="argmax actions of the policy")


def latency_of(args: argparse.Namespace) -> Latency:
    """The oracle `Latency` of `add_runtime_flags`' flags."""
    return Latency(args.describe_s, args.segment_s, args.detect_s)


def train_parser(
    description: str = "Train APEX's action policy with PPO", compile_cache: bool = False
) -> argparse.ArgumentParser:
    """The parser of `train.py`: TRAIN_FLAGS, then --out, --dataset, --resume, --overwrite,
    --compare-episodes, --paper-reward, --no-progress, --devices, --distributed, and with
    compile_cache the cache flags
    (`add_compile_cache_flag`; the benchmarks, which time compiles, leave them out)."""
    parser = Parser(description=description)
    add_flags(
        parser,
        TrainConfig(),
        TRAIN_FLAGS,
        choices={
            "env.backend": BACKENDS,
            "compute_dtype": COMPUTE_DTYPES,
            "conv_impl": CONV_IMPLS,
            "env.observation": OBSERVATIONS,
        },
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("runs/default"),
        help="run directory (default: runs/default)",
    )
    add_dataset_flag(parser)
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its checkpoint (a larger --total-steps extends it)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run in --out (a directory holding a run is refused without this or "
        "--resume)",
    )
    parser.add_argument(
        "--compare-episodes",
        type=int,
        default=2,
        help="episodes per training task that the trained and a random policy fly at the end, "
        "to show what was learned (0: skip; default: 2)",
    )
    parser.add_argument(
        "--paper-reward",
        action="store_true",
        help="train with the paper's eq. 5-7 as printed: --no-saturate-expl --no-attr-once "
        "--progress-weight 0 (the default budget's reward bounds them: "
        "experiments.training.QUICK_REWARD)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--devices",
        type=positive_int("devices", minimum=0),
        default=1,
        help="devices the environments are split over, one global batch (0: all visible "
        "devices, of every process with --distributed; --num-envs must divide by it; default: 1)",
    )
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="one process of a multi-process run: call jax.distributed.initialize() first, "
        "which finds the coordinator, process count and id in the cluster's environment "
        "(SLURM, Open MPI, ...) unless the three flags below give them; --devices then counts "
        "the devices of all processes",
    )
    for flag, kind, text in (
        ("--coordinator", str, "host:port of process 0's coordinator service"),
        ("--num-processes", positive_int("num-processes"), "processes in the run"),
        ("--process-id", positive_int("process-id", minimum=0), "this process's index"),
    ):
        parser.add_argument(flag, type=kind, default=None, help=f"with --distributed: {text}")
    if compile_cache:
        add_compile_cache_flag(parser)
    return parser


def parse_train_args(
    argv=None, description: str | None = None, compile_cache: bool = False
) -> tuple[TrainConfig, argparse.Namespace]:
    """(the `TrainConfig` the flags describe, the parsed namespace) of `argv` (None: sys.argv).
    A bad value exits with one line naming the flag (`core.config.parse_flags`). With
    compile_cache, the cache flags are parsed too and the cache is turned on."""
    parser = train_parser(description or "Train APEX's action policy with PPO", compile_cache)
    config, args = parse_flags(parser, TrainConfig(), TRAIN_FLAGS, argv)
    if args.paper_reward:
        printed = RewardParams(alpha=config.env.reward_params.alpha)
        for name in ("saturate_expl", "attr_once", "progress_weight"):
            path = f"env.reward_params.{name}"
            config = replace_path(config, path, getattr(printed, name))
    if args.compare_episodes < 0:
        parser.error("argument --compare-episodes: must be >= 0")
    if args.resume and args.overwrite:
        parser.error("argument --overwrite: not allowed with --resume")
    for name in ("out", "dataset"):
        path = getattr(args, name)
        if path.exists() and not path.is_dir():
            parser.error(f"argument --{name}: {path} is a file, not a directory")
    if compile_cache:
        use_compile_cache(args)
    if args.distributed:  # before anything else touches the devices
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    elif {args.coordinator, args.num_processes, args.process_id} != {None}:
        parser.error("--coordinator, --num-processes and --process-id need --distributed")
    return config, args


def user_error(error: Exception) -> str:
    """One line for an error a user can fix (a refused resume, a missing or corrupt file), with
    each `TRAIN_FLAGS` field path it names followed by its flag."""
    message = " ".join(str(error).split())
    for path in sorted(TRAIN_FLAGS, key=len, reverse=True):
        message = re.sub(rf"(?<![\w.]){re.escape(path)}\b", f"{path} ({flag_name(path)})", message)
    return message
