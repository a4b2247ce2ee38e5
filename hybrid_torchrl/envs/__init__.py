"""envs."""

from hybrid_torchrl.envs.apple.gym_env import register_apple_env

# `import hybrid_torchrl.envs` makes gymnasium.make("HybridTorchRL/AppleGame-v0") work.
register_apple_env()

from hybrid_torchrl.envs.torcs.env import register_torcs_env  # noqa: E402

# ... and gymnasium.make("HybridTorchRL/Torcs-v0") (TORCS itself is only needed at make time).
register_torcs_env()
