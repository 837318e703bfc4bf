"""Pure-JAX PPO learner for APEX (see DESIGN.md, "Learner").

No optax, no flax modules: parameters are plain pytrees (dicts and lists of arrays) and every
layer is an ``init``/``apply`` pair of pure functions.

Modules:
    nn      -- orthogonal initialiser, dense and NCHW conv layers, activations.
    adam    -- Adam (Kingma & Ba, with bias correction), global-norm clipping, linear schedule.
    policy  -- the paper's actor-critic network (three map CNNs + self state, actor/critic MLPs).
"""
