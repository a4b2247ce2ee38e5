"""The HalfCheetah GAIL benchmark's parts: ``pipeline`` (hybrid-torchrl's side) and
``imitation_gail`` (the `imitation` library's side, run in its own virtual environment)."""
