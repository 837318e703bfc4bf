"""The agent around the simulator: the learned policy, target grounding and the baselines.

Modules:
    policy    -- the paper's actor-critic network (three map CNNs + self state, actor / critic
                 MLPs) over `ppo.nn` layers.
    baselines -- random, frontier-based exploration and APEX's heuristic action rules.
    grounding -- the paper's Target Grounding Module in the simulator: a GroundingDINO-like
                 detector with per-instance boxes and an error model (misses, false positives
                 on distractors and look-alikes) over the rendered label and instance images,
                 and the RP estimate of the accepted box's position.
"""
