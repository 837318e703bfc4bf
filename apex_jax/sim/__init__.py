"""The batched simulator: scenes, tasks, rendering, simulated perception, the env and its
adapters.

- `scenes`: the class table and deterministic procedural worlds (uint8 label and instance grids,
  object colours; scene frame: origin (0, 0, 0) at the low corner, x east, y north, z up, m).
- `render`: ray marching of the label grids (depth, label and instance images).
- `observe`: a frame and what it marks in the map grid, from one march of its rays.
- `perception`: simulated perception, one module and one error model per paper model: CAP +
  SEG (`captions`: relevance-scored captions and their masks) and GD + RP (`detector`: boxes of
  the goal and their 3D points), over the rendered label, instance and depth images.
- `motion`: the action sets and the swept collision check.
- `tasks`: instance-level episodes (goal, hidden start, certified route), APEX's train / eval
  splits and the on-disk dataset directory; `geodesic`, `oracle` (lattice routes) and
  `visibility` (instance pixel counts) serve it.
- `offline`: the offline attraction maps of the training tasks.
- `brax_api`: brax's `Env` / `State` interface without importing brax.
- `env`: `AerialObjectNav`, the batched environment, and `EnvConfig`.
- `splits`: the one door from disk: a dataset split (built when missing) and the env from it.
- `gym`: the gymnasium adapters (`ApexAerialNav-v0`, a vector env); `sb3`: a
  Stable-Baselines3 VecEnv over the vector env.
- `picture`: NumPy pictures of a scene from above and of an env state.
"""
