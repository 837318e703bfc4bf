"""The agent around the simulator: the learned policy, the baselines and the evaluation methods,
and the deployable agent runtime (its target grounding runs the simulated detector,
`sim.perception.detector`, or a served one).

- `policy`: the paper's actor-critic network (three map CNNs + self state, actor / critic MLPs)
  over `ppo.nn` layers.
- `baselines`: random, frontier-based exploration and APEX's heuristic action rules.
- `actors`: what a method does at each decision of a batch of episodes: a trained policy, a
  baseline rule, random actions with a stop, hover, the certified route.
- `methods`: the registry of evaluation methods (actor, grounding, policy, cost), the one place
  a method is added.
- `perception`: the perception protocol (describe = CAP, segment = SEG, detect = GD) and the
  oracle backend; `openai_perception`: an OpenAI-compatible client serving describe and detect.
- `world`: the world protocol (observe, act, fly_to) over the simulator.
- `exchange`: the versioned, single-writer map exchange between the runtime's threads.
- `runtime`: the async / sync agent runtime (paper sec. 3.6, algorithm 1).
"""
