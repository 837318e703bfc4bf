"""The exact kernels every other wing builds on (nothing here imports the rest of the package).

- `geometry`: poses, cameras, the voxel grid and the frames between them.
- `raycast`: voxel traversal (exploration visibility) and occupancy marking.
- `maps`: the three APEX maps and their update from one depth frame (paper eq. 1-4, 8).
- `rewards`: the dense and sparse rewards from a map update (paper eq. 5-7).
- `checks`: argument checking shared by the public functions.
- `config`: configuration trees as JSON and back, CLI flags made from their fields.
- `files`: atomic file writes.
- `backends`: optional Warp kernels behind the pure-JAX functions.
"""
