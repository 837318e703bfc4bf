"""Simulated perception: the simulator's stand-ins for the paper's models, each one module with
one error-model parameter block, computed from the renderer's label, instance and depth images.

- `captions`: CAP + SEG (sec. 3.2), the VLM's relevance-scored captions of the objects in view
  and Grounded-SAM's masks of them, the online attraction map's inputs: `perceive`, its error
  model `PerceptionParams` and the commonsense relevance table.
- `detector`: GD + RP (sec. 3.4), GroundingDINO's boxes of the goal and their 3D points, the
  target grounding's input: `detect`, `candidates` and its error model `DetectorParams`.
- `objects`: what both read from a frame: per-pixel (class, instance, colour) ids and how an
  object relates to the goal description (`GOAL`, `DISTRACTOR`, `OTHER`).
- `draws`: the random draws both make: one uniform draw per key, hashed per-object draws, and
  the persistent and per-frame noise of text scores (`score_noise`).

Every model is pure JAX (jit / vmap over frames, goals and keys); both keys None is the model
without noise. `docs/perception.md` gives the sources of the defaults.
"""
