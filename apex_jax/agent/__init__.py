"""The hierarchical agent around the learned policy (DESIGN.md, "Asynchronous runtime").

Modules:
    grounding -- the paper's Target Grounding Module in the simulator: a detector modelled on
                 the rendered label image, and the RP estimate of the detected target's position.
"""
