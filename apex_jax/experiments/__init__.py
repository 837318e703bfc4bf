"""Experiments: the configuration, training, curriculum, logging, evaluation, metrics and plots
that wire the learner (`apex_jax.ppo`) to the simulator (`apex_jax.sim`) and the agent
(`apex_jax.agent`). The CLIs (`train.py`, `eval.py`, `benchmarks/`) sit on top."""
