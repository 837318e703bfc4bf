"""APEX's two-stage curriculum (the authors' code): stage 1 trains exploration and safety
only (no attraction, success or goal-progress reward); stage 2 fine-tunes with the full reward
R = R_attr + alpha R_expl + R_sparse. Between stages the observation normaliser's statistics are
carried over and the reward normaliser is reset, as the authors did.
"""

from __future__ import annotations

from apex_jax.ppo import normalize
from apex_jax.ppo.ppo import TrainState
from apex_jax.sim.env import AerialObjectNav

__all__ = ["begin_stage_two", "stage_env"]


def stage_env(env: AerialObjectNav, stage: int) -> AerialObjectNav:
    """`env` (same scenes, tasks and static config) with the reward of `stage`: stage 1 scales
    attraction, success and progress by 0, stage 2 by 1 (`with_reward_scale`). The factors are
    env leaves, so both stages run one compiled update."""
    if stage not in (1, 2):
        raise ValueError(f"stage must be 1 or 2, got {stage}")
    on = float(stage == 2)
    return env.with_reward_scale(on, on, on)


def begin_stage_two(state: TrainState) -> TrainState:
    """Carry params, optimiser, observation statistics and envs over; reset the reward scaler."""
    return state._replace(reward_scaler=normalize.scaler_init(state.episode_return.shape[0]))
