"""The evaluation methods: one registry, one entry per method.

A `Method` says how it acts (its actor on an env, `agent.actors`), how its episodes are
grounded (`GROUNDING`), what it may read, which trained policy it flies (the observation mode
that policy reads, or none), what an episode costs on the CPU, and whether it is a rule that
knows nothing of the goal. `register` adds one; eval.py (`--methods`), the paper's cells
(`experiments.paper`), the difficulty report (`experiments.difficulty`) and the benchmarks find
methods here (`lookup`, `actor`), so a method is added by one `register` call.

The registered methods (the paper's Tables 1 and 4 and the suite's references): apex (the
trained policy, grounded by the detector), random (the paper's random agent: random actions and
a stop, no grounding), fbe and heuristic (the paper's baselines; "heuristic" is also "w/o
RL-AD"), no-tg ("w/o TG": the policy, grounded at the attraction peak), hover (never moves),
oracle (flies the task's certified route: it knows the goal), no-map ("w/o 3D map": a policy
trained on the "images" observation, with APEX's grounding), safe-random (a random walk that
avoids the obstacle map) and straight (forward forever). docs/benchmark.md tabulates them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from apex_jax.agent import actors, baselines
from apex_jax.agent.actors import Act
from apex_jax.sim.env import OBSERVATIONS, AerialObjectNav

__all__ = [
    "DEFAULT_CPU_S",
    "GROUNDING",
    "METHODS",
    "Maker",
    "Method",
    "actor",
    "cpu_estimate_s",
    "lookup",
    "register",
    "rule",
]

GROUNDING = ("detector", "attraction-peak", "none")
"""The evaluation runner's grounding modes (`experiments.evaluation`'s module docstring): the
simulated detector on every frame, the attraction map's peak once it is high enough ("w/o TG"),
or none (only the method's STOP declares an estimate)."""

DEFAULT_CPU_S = 5.7
"""`Method.cpu_s` of a method nobody timed: APEX's measured seconds on the shipped suite (the
maps and the detector on every frame and a network's forward pass per decision)."""

Maker = Callable[[AerialObjectNav, Callable | None, bool], Act]
"""make(env, policy, greedy) -> the method's `Act` on env's batch; policy: the trained policy
(`agent.policy.load_policy`'s act), None for a method that flies none; greedy: its argmax
actions instead of samples."""


@dataclasses.dataclass(frozen=True)
class Method:
    """One evaluation method.

    name: what users type (eval.py --methods; no comma). make: its actor (`Maker`). reads: what
    it may read beside the frames every method sees through the same perception models (text,
    the "may read" column of docs/benchmark.md). grounding: one of `GROUNDING` ("detector").
    policy: the `EnvConfig.observation` of the trained policy it flies ("maps" or "images"),
    None when it flies none (then it needs no checkpoint). cpu_s: seconds an episode of 200
    decisions takes on this project's 2-core CPU at a 64 x 64 mapping and a 256 x 256 grounding
    frame in batches of 120, for eval.py's estimate: apex and no-map measured on the shipped
    suite `data/apex-v2` (120 episodes, `benchmarks/results/suite-v2-cpu`), the others on the
    earlier instance suite `data/apex` (360 episodes a method, sharing the cores with a test
    run), where APEX took 1.1 s, about a fifth of its apex-v2 time; `DEFAULT_CPU_S` for a
    method nobody timed. knows_nothing: a rule that reads nothing of the goal, its
    description or the maps' semantics and plans nothing (random, hover, straight,
    safe-random): the floor a suite must hold down, which the difficulty report flies.
    """

    name: str
    make: Maker
    reads: str
    grounding: str = "detector"
    policy: str | None = None
    cpu_s: float = DEFAULT_CPU_S
    knows_nothing: bool = False

    def __post_init__(self):
        if not self.name or self.name != self.name.strip() or "," in self.name:
            raise ValueError(f"a method's name is a word without commas, got {self.name!r}")
        if self.grounding not in GROUNDING:
            raise ValueError(f"grounding must be one of {GROUNDING}, got {self.grounding!r}")
        if self.policy is not None and self.policy not in OBSERVATIONS:
            raise ValueError(f"policy must be None or one of {OBSERVATIONS}, got {self.policy!r}")
        if not self.cpu_s > 0:
            raise ValueError(f"cpu_s must be > 0, got {self.cpu_s}")


METHODS: dict[str, Method] = {}
"""The registry, {name: Method} in registration order (eval.py lists them in this order)."""


def register(method: Method) -> Method:
    """Add `method` to `METHODS` under its name and return it; ValueError if the name is taken."""
    if method.name in METHODS:
        raise ValueError(f"method {method.name!r} is registered already")
    METHODS[method.name] = method
    return method


def lookup(name: str) -> Method:
    """The registered method `name`; ValueError naming the registered ones otherwise."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose from {tuple(METHODS)}")
    return METHODS[name]


def actor(
    name: str, env: AerialObjectNav, policy: Callable | None = None, greedy: bool = False
) -> tuple[Act, str]:
    """(act, grounding mode) of method `name` on env. policy: `agent.policy.load_policy`'s act,
    needed by a method that flies a trained policy, whose env must be in the method's
    observation mode (`Method.policy`; `experiments.evaluation.policy_env` builds it from the
    saved policy). ValueError for an unknown name, a missing policy or another mode."""
    method = lookup(name)
    if method.policy is not None:
        if policy is None:
            raise ValueError(f"method {name!r} needs a trained policy (--checkpoint)")
        if env.config.observation != method.policy:
            raise ValueError(
                f"method {name!r} flies a policy of the {method.policy!r} observation "
                f"(train.py --observation {method.policy}), got an env and policy of "
                f"{env.config.observation!r}"
            )
    return method.make(env, policy, greedy), method.grounding


def cpu_estimate_s(episodes: dict[str, int], max_steps: int) -> float:
    """Seconds a 2-core CPU takes for `episodes` {method: count} of `max_steps` decisions at
    64 x 64 / 256 x 256 (`Method.cpu_s`, scaled by the episode length)."""
    return sum(lookup(name).cpu_s * count for name, count in episodes.items()) * max_steps / 200


def rule(action: baselines.Action) -> Maker:
    """The `Maker` of a method that flies an action rule act(env, key, state_of_one_env) ->
    i32[] (`agent.baselines`) on every env of the batch (`actors.baseline_actor`)."""
    return lambda env, policy, greedy: actors.baseline_actor(env, action)


def _trained(env: AerialObjectNav, policy: Callable | None, greedy: bool) -> Act:
    """The `Maker` of the methods that fly the trained policy (`actors.policy_actor`)."""
    assert policy is not None  # `actor` refuses a policy method without one
    return actors.policy_actor(policy, greedy)


register(Method("apex", _trained, "all three maps (its observation)", policy="maps", cpu_s=5.7))
register(
    Method(
        "random",
        lambda env, policy, greedy: actors.random_stop_actor(env),
        "nothing",
        grounding="none",
        cpu_s=0.17,
        knows_nothing=True,
    )
)
register(
    Method(
        "fbe",
        rule(baselines.frontier_action),
        "the exploration and obstacle maps, never semantics",
        cpu_s=6.5,
    )
)
register(Method("heuristic", rule(baselines.heuristic_action), "all three maps", cpu_s=12.2))
register(
    Method(
        "no-tg",
        _trained,
        "all three maps",
        grounding="attraction-peak",
        policy="maps",
        cpu_s=0.17,
    )
)
register(
    Method(
        "hover",
        lambda env, policy, greedy: actors.hover_actor(),
        "its own frames",
        cpu_s=0.17,
        knows_nothing=True,
    )
)
register(
    Method(
        "oracle",
        lambda env, policy, greedy: actors.oracle_actor(env),
        "the goal's position (through its route)",
        cpu_s=0.58,
    )
)
register(
    Method(
        "no-map", _trained, "the frame's depth and attraction images", policy="images", cpu_s=7.8
    )
)
register(  # not timed: DEFAULT_CPU_S, APEX's (it reads the obstacle map every decision)
    Method(
        "safe-random", rule(baselines.safe_random_action), "the obstacle map", knows_nothing=True
    )
)
register(  # not timed: the oracle's (the detector on every frame, no planning)
    Method("straight", rule(baselines.straight_action), "nothing", cpu_s=0.58, knows_nothing=True)
)
