"""Pure-JAX PPO learner for APEX (docs/architecture.md, "Learner").

No optax, no flax modules: parameters are plain pytrees (dicts and lists of arrays) and every
layer is an ``init``/``apply`` pair of pure functions.

Modules:
- `nn`: orthogonal initialiser, dense and NCHW conv layers, activations.
- `adam`: Adam (Kingma & Ba, with bias correction), global-norm clipping, linear schedule.
- `losses`: GAE and the clipped PPO objective.
- `normalize`: running observation / reward normalisers.
- `ppo`: `make_train`: rollout, GAE, epochs and minibatches as scans.
- `sharding`: the environments split over a mesh of devices, one global batch.
- `checkpoint`: atomic save / load of train states.
"""
