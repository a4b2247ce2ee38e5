"""envs."""

from hybrid_torchrl.envs.apple.gym_env import register_apple_env

# `import hybrid_torchrl.envs` makes gymnasium.make("HybridTorchRL/AppleGame-v0") work.
register_apple_env()
