"""apex_jax: the APEX aerial object-goal-navigation agent as a batched JAX simulation and training
stack. Wings (`docs/architecture.md`): `core` (geometry, ray casting, maps, rewards), `sim` (scenes,
tasks, rendering, simulated perception, the brax env and gymnasium adapters), `agent` (policy,
grounding, baselines), `ppo` (the learner), `experiments` (training, evaluation, metrics),
`cli` (the entry points);
`maps` is `core.maps` under the import path users had before the wings.

Importing the package registers the gymnasium id `ApexAerialNav-v0` (when gymnasium is installed;
its entry points live in `apex_jax.sim.gym` and load on the first `gymnasium.make`):

    import apex_jax, gymnasium
    env = gymnasium.make("ApexAerialNav-v0", dataset_dir="data/apex")
"""

ENV_ID = "ApexAerialNav-v0"


def register_envs() -> None:
    """Register `ENV_ID` (single and vector entry points) with gymnasium; idempotent, and a no-op
    without gymnasium."""
    try:
        import gymnasium
    except ImportError:
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="apex_jax.sim.gym:make_env",
            vector_entry_point="apex_jax.sim.gym:make_vector_env",
        )


register_envs()
