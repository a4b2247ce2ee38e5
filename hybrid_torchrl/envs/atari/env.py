"""``make_gopher_env``: Gopher with the paper's DQN preprocessing (Table I), batched or single.

Preprocessing, identical in both backends:

- frame skip 4: each action is repeated for 4 emulator frames and their rewards summed;
- max-pool of the last two frames of each step (Atari sprites flicker);
- grayscale (ALE's palette), 84x84 area resize (OpenCV's ``INTER_AREA``);
- 4 stacked frames, oldest first: ``"observation"`` is ``uint8`` ``[*B, 4, 84, 84]``; right after
  a reset the three older frames are zeros;
- no-op starts: an episode begins after a uniform number of no-op frames in ``[0, 29]``;
- no FIRE press at reset (Gopher does not need one);
- rewards are the real game scores (20 per filled hole, 100 per bonked gopher, ...), never
  clipped here, so that episode returns are comparable with human scores. DQN's reward clipping
  belongs to the loss or trainer side (e.g. ``torch.clamp(reward, -1, 1)`` before the TD target);
- episodic life is off by default (evaluation setting); with ``terminal_on_life_loss=True`` a lost
  carrot sets ``terminated`` and the game goes on at the next reset, as DeepMind's
  ``EpisodicLifeEnv`` does for training;
- sticky actions off by default (``sticky_actions=0.0``, the deterministic setting of the DQN
  papers); ``0.25`` is the ALE v5 recommendation (Machado et al., 2018);
- episodes are truncated after ``max_episode_steps`` agent steps (default 27,000 = 108,000
  frames = 30 minutes of play).
"""

from __future__ import annotations

import torch
from torchrl.envs import EnvBase, TransformedEnv

from hybrid_torchrl.envs.atari.constants import DEFAULT_MAX_EPISODE_STEPS, GOPHER_ROM
from hybrid_torchrl.envs.atari.frames import GopherStateTransform
from hybrid_torchrl.envs.atari.single import AtariSingleEnv
from hybrid_torchrl.envs.atari.vector import AtariVectorEnvWrapper

BACKENDS = ("vector", "single")


def make_gopher_env(
    num_envs: int = 1,
    *,
    backend: str = "vector",
    device: torch.device | str = "cpu",
    seed: int | None = None,
    noop_max: int = 30,
    frame_skip: int = 4,
    frame_stack: int = 4,
    terminal_on_life_loss: bool = False,
    reward_clipping: bool = False,
    sticky_actions: float = 0.0,
    full_action_space: bool = False,
    max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
    num_threads: int = 0,
    thread_affinity_offset: int = -1,
    compact_state: bool = False,
) -> EnvBase:
    """Builds Gopher as a torchrl env with the DQN preprocessing described in this module.

    Args:
        num_envs: games in the batch. ``backend="vector"`` gives ``batch_size=[num_envs]`` (also
            for 1); ``backend="single"`` needs ``num_envs=1`` and gives ``batch_size=[]``.

    Keyword Args:
        backend: ``"vector"``: ale-py's C++ vector env as one batched torchrl env (the fast
            path for training and collection); ``"single"``: one emulator with the same
            preprocessing in torch, exposing the colour screen and RAM (keyboard play, proxy).
        device: where observations, rewards and dones are put.
        seed: seeds the games (``seed``, ``seed + 1``, ... in a batch); ``None`` leaves them
            unseeded. Same seed and same actions give the same observations and rewards.
        noop_max: no-op frames at reset are uniform in ``[0, noop_max - 1]``.
        frame_skip: emulator frames per agent step (Table I: 4).
        frame_stack: frames per observation (Table I: 4).
        terminal_on_life_loss: a lost carrot sets ``terminated``; the game continues at reset.
        reward_clipping: must stay ``False``: scores are real game scores and clipping is the
            loss's job. Passing ``True`` raises a ``ValueError`` saying so.
        sticky_actions: repeat-action probability, ``0.0`` (default) or ``0.25`` (ALE v5).
        full_action_space: 18 actions instead of Gopher's 8 (see ``GOPHER_ACTIONS``).
        max_episode_steps: truncation horizon in agent steps.
        num_threads: C++ worker threads of the vector backend (``0``: one per core).
        thread_affinity_offset: the vector backend's worker ``i`` runs pinned to core
            ``thread_affinity_offset + i``; ``-1`` (default) does not pin (see
            :class:`~hybrid_torchrl.envs.atari.vector.AtariVectorEnvWrapper`).
        compact_state: also write ``"state"``, the compact vector that
            :class:`~hybrid_torchrl.envs.atari.frames.GopherStateTransform` reads off the frames.

    Returns:
        An :class:`~torchrl.envs.EnvBase` whose ``"action"`` is ``Categorical(8)`` (or 18).

    Examples:
        >>> env = make_gopher_env(4, seed=0)
        >>> env.rollout(2)["next", "reward"].shape
        torch.Size([4, 2, 1])
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if reward_clipping:
        raise ValueError(
            "reward_clipping=True is not supported: the env reports real Gopher scores; "
            "clip rewards in the loss or trainer (e.g. torch.clamp(reward, -1, 1))"
        )
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
    common = {
        "device": device,
        "noop_max": noop_max,
        "frame_skip": frame_skip,
        "frame_stack": frame_stack,
        "terminal_on_life_loss": terminal_on_life_loss,
        "sticky_actions": sticky_actions,
        "full_action_space": full_action_space,
        "max_episode_steps": max_episode_steps,
    }
    if backend == "vector":
        env: EnvBase = AtariVectorEnvWrapper(
            GOPHER_ROM,
            num_envs,
            num_threads=num_threads,
            thread_affinity_offset=thread_affinity_offset,
            **common,
        )
    else:
        if num_envs != 1:
            raise ValueError(
                f"backend='single' runs one game, got num_envs={num_envs!r}; "
                "use backend='vector' for a batch"
            )
        # Seeding at construction loads the ROM once instead of twice.
        env = AtariSingleEnv(GOPHER_ROM, seed=seed, **common)
        seed = None
    if seed is not None:
        env.set_seed(seed)
    if compact_state:
        env = TransformedEnv(env, GopherStateTransform())
    return env
