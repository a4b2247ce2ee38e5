"""A scripted stand-in for a person playing the Apple game (a *human proxy*, not a human).

Data recorded with it must be labelled :data:`SOURCE` (``"human_proxy"``); ``"human"`` is kept
for data a real person recorded at the keyboard.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from hybrid_torchrl.envs.apple.game import REST, AppleGameConfig
from hybrid_torchrl.envs.apple.greedy import cell_offsets

SOURCE = "human_proxy"


@dataclass(frozen=True)
class HumanProxyParams:
    """Traits of :class:`AppleHumanProxy`.

    The defaults (0.2-0.4 s reactions at 10 ticks/s) make the proxy take about half as many
    apples as the greedy optimum, as the paper's human did against DQN (18.7 vs 36.3).

    Args:
        reaction_delay: ``(low, high)``: after an apple appears the proxy rests for a number of
            ticks drawn uniformly from ``low..high`` (inclusive), once per apple, as a person
            needs time to notice it and react.
        heading_noise: standard deviation in radians of the error added each tick to the
            direction toward the apple: people misjudge the angle.
        straight_preference: in ``[0, 1]``: 0 splits directions into 8 equal 45-degree sectors
            (as the greedy policy does), 1 never moves diagonally; in between, the diagonal
            sectors are ``45 * (1 - straight_preference)`` degrees wide. People press one arrow
            key more readily than two.
        hesitation: probability per tick of resting while the apple is in sight (a pause).
    """

    reaction_delay: tuple[int, int] = (2, 4)
    heading_noise: float = 0.35
    straight_preference: float = 0.6
    hesitation: float = 0.03

    def __post_init__(self) -> None:
        low_high = self.reaction_delay
        if (
            not isinstance(low_high, tuple)
            or len(low_high) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in low_high)
            or low_high[0] < 0
            or low_high[1] < low_high[0]
        ):
            raise ValueError(
                f"reaction_delay must be a tuple (low, high) of ints with 0 <= low <= high, "
                f"got {low_high!r}"
            )
        if not isinstance(self.heading_noise, (int, float)) or not self.heading_noise >= 0:
            raise ValueError(f"heading_noise must be a number >= 0, got {self.heading_noise!r}")
        if not isinstance(self.straight_preference, (int, float)) or not (
            0.0 <= self.straight_preference <= 1.0
        ):
            raise ValueError(
                f"straight_preference must be in [0, 1], got {self.straight_preference!r}"
            )
        if not isinstance(self.hesitation, (int, float)) or not (0.0 <= self.hesitation < 1.0):
            raise ValueError(f"hesitation must be in [0, 1), got {self.hesitation!r}")


class AppleHumanProxy(TensorDictModuleBase):
    """Scripted human-like Apple-game policy: reads ``"state"``, writes ``"action"``.

    Per game it remembers the apple it last saw, its remaining reaction delay and the time left,
    so it runs on a batched env of any batch size with no loop over the batch. A new apple (its
    position changed, it reappeared, or its age dropped) starts a reaction delay; a new episode
    (the time-left feature went up) or a change of batch shape clears the memory. Its traits are
    in :class:`HumanProxyParams`; randomness comes from its own ``torch.Generator``.

    Args:
        config: rules the states come from (default :class:`AppleGameConfig()`).
        params: behaviour traits (default :class:`HumanProxyParams()`).
        seed: seed of the proxy's generator (None: non-deterministic).
        state_key: key of the compact state.
        action_key: key the action is written to.

    Examples:
        >>> from hybrid_torchrl.envs.apple import AppleGameEnv
        >>> env = AppleGameEnv((4,), obs_type="state", seed=0)
        >>> rollout = env.rollout(150, AppleHumanProxy(seed=0))
    """

    source = SOURCE

    def __init__(
        self,
        config: AppleGameConfig | None = None,
        params: HumanProxyParams | None = None,
        *,
        seed: int | None = None,
        state_key: str = "state",
        action_key: str = "action",
    ) -> None:
        super().__init__()
        self.config = AppleGameConfig() if config is None else config
        self.params = HumanProxyParams() if params is None else params
        if not isinstance(self.params, HumanProxyParams):
            raise ValueError(f"params must be HumanProxyParams, got {type(self.params).__name__}")
        self.in_keys = [state_key]
        self.out_keys = [action_key]
        self._seed = seed
        self._rng: torch.Generator | None = None
        self._memory: dict[str, torch.Tensor] | None = None

    def reset(self) -> None:
        """Forgets every game (the next call starts afresh)."""
        self._memory = None

    def _generator(self, device: torch.device) -> torch.Generator:
        if self._rng is None or self._rng.device != device:
            self._rng = torch.Generator(device=device)
            if self._seed is None:
                self._rng.seed()
            else:
                self._rng.manual_seed(self._seed)
        return self._rng

    def act(self, state: torch.Tensor) -> torch.Tensor:
        """Actions for a batch of state vectors ``[*B, STATE_DIM]`` -> int64 ``[*B]``."""
        batch_shape = state.shape[:-1]
        flat = state.reshape(-1, state.shape[-1])
        n, device = flat.shape[0], flat.device
        rng = self._generator(device)
        params = self.params
        dx, dy, present = cell_offsets(flat, self.config)
        apple_xy, age, time_left = flat[:, 2:4], flat[:, 5], flat[:, 6]

        memory = self._memory
        if (
            memory is None
            or memory["time_left"].shape != (n,)
            or memory["time_left"].device != device
        ):
            fresh = torch.ones(n, dtype=torch.bool, device=device)
            memory = {
                "apple": torch.full((n, 2), -1.0, device=device),
                "present": torch.zeros(n, dtype=torch.bool, device=device),
                "age": torch.zeros(n, device=device),
                "time_left": torch.full((n,), 2.0, device=device),
                "delay": torch.zeros(n, dtype=torch.int64, device=device),
            }
        else:
            fresh = time_left > memory["time_left"]

        new_apple = present & (
            fresh
            | ~memory["present"]
            | (apple_xy != memory["apple"]).any(dim=-1)
            | (age < memory["age"])
        )
        low, high = params.reaction_delay
        drawn = torch.randint(low, high + 1, (n,), generator=rng, device=device)
        delay = torch.where(new_apple, drawn, torch.where(fresh, 0, memory["delay"]))
        waiting = delay > 0

        # Noisy heading, quantised to 8 directions with narrowed diagonal sectors.
        angle = torch.atan2(dy.to(torch.float32), dx.to(torch.float32))
        noise = torch.randn(n, generator=rng, device=device) * params.heading_noise
        angle = angle + noise
        sector = torch.round(angle / (math.pi / 4)) % 8  # 0 = right, 2 = down, ... (y down)
        offset = (angle - sector * (math.pi / 4) + math.pi) % (2 * math.pi) - math.pi
        is_diagonal = (sector % 2) == 1
        half_width = (math.pi / 8) * (1.0 - params.straight_preference)
        # A diagonal heading outside the narrowed sector snaps to the nearer straight move.
        snap = is_diagonal & (offset.abs() > half_width)
        sector = torch.where(snap, (sector + offset.sign()) % 8, sector)
        heading = sector * (math.pi / 4)
        move_x = torch.cos(heading).round().to(torch.int64)
        move_y = torch.sin(heading).round().to(torch.int64)
        move = 3 * (move_y + 1) + (move_x + 1)

        hesitate = torch.rand(n, generator=rng, device=device) < params.hesitation
        arrived = (dx == 0) & (dy == 0)
        rest = ~present | waiting | hesitate | arrived
        action = torch.where(rest, torch.full_like(move, REST), move)

        self._memory = {
            "apple": apple_xy.clone(),
            "present": present.clone(),
            "age": age.clone(),
            "time_left": time_left.clone(),
            "delay": (delay - 1).clamp(min=0),
        }
        return action.reshape(batch_shape)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.act(tensordict.get(self.in_keys[0])))
        return tensordict
