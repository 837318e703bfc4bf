"""The entry points, one module each (`python -m apex_jax.cli.X`), the top wing: any of them
may import every other wing, and nothing imports them.

- `train`: train APEX's action policy with PPO (`python train.py` calls it).
- `eval`: score policies and baselines with the paper's metrics (`python eval.py` calls it).
- `tasks`: build, summarise or report on a task-suite directory (`build` / `info` / `stats`).
- `offline`: the offline attraction maps of a dataset's splits.
- `run`: fly one task with the agent runtime (paper sec. 3.6).
- `paper`: the paper's experiments as resumable cells, and their report.
- `viz`: a picture of a task, a short flight and its maps.
"""
