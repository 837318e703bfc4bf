"""The batched simulator's offline side and its simulated perception.

- `scenes`: the project's class table and deterministic procedural worlds (uint8 label grids,
  scene frame: origin (0, 0, 0) at the low corner, x east, y north, z up, metres).
- `relevance`: the commonsense target/context relevance table and `perceive`, the simulated
  stand-in for the paper's VLM scoring (CAP) and segmentation (SEG).
- `tasks`: episodes (start, target, description, geodesic distance), APEX's train / eval splits
  and the on-disk dataset directory.
- `render`: ray marching of the label grids (depth + label images).
"""
