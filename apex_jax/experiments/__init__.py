"""Experiments: what wires the learner (`apex_jax.ppo`) to the simulator (`apex_jax.sim`) and the
agent (`apex_jax.agent`). The entry points (`apex_jax.cli`, `benchmarks/`) sit on top.

- `training`: the two-stage training run (`TrainConfig`, `train`); `curriculum`: its stages;
  `logs`: its metrics files and progress line.
- `flags`: flags and argument types the entry points share (made from the configuration trees).
- `evaluation`: the evaluation runner (`EvalConfig`, `evaluate`); `metrics`: the paper's SR,
  NE, OSR, SPL and their intervals; `scoring`: the trained policy against random actions.
- `runtime_eval`: one task flown by the agent runtime and scored as the evaluation does.
- `difficulty`: the task suite's difficulty report (the rules that know nothing, the oracle).
- `paper`: the paper's tables as resumable cells and their report.
- `viz`: plots; `video`: episode videos.
- `benchmarking`: provenance and timing shared by `benchmarks/`.
"""
