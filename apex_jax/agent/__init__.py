"""The agent around the simulator: the learned policy, target grounding and the baselines.

Modules:
    policy    -- the paper's actor-critic network (three map CNNs + self state, actor / critic
                 MLPs) over `ppo.nn` layers.
    baselines -- random, frontier-based exploration and APEX's heuristic action rules.
    actors    -- what a method does at each decision of a batch of episodes: a trained policy,
                 a baseline rule, random actions with a stop, hover, the certified route.
    methods   -- the registry of evaluation methods (actor, grounding, policy, cost), the one
                 place a method is added.
    grounding -- the paper's Target Grounding Module in the simulator: a GroundingDINO-like
                 detector with per-instance boxes and an error model (misses, false positives
                 on distractors and look-alikes) over the rendered label and instance images,
                 and the RP estimate of the accepted box's position.
"""
