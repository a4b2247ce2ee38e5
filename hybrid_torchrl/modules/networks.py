"""Networks of the paper's agents: the Nature-DQN CNN, the dropout student and the
discriminator, their vector torsos built on torchrl's MLP."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torchrl.envs.transforms import RunningMeanStd
from torchrl.modules import MLP
from torchrl.modules.models.models import DuelingMlpDQNet

CNN_LAYOUTS = ("nature", "nips")
"""The conv stacks :class:`NatureCNN` builds: Mnih et al.'s 2015 (Nature) and 2013 (NIPS) DQN."""

STUDENT_HEADS = ("joint", "factored")
"""How a discrete student's action distribution is built: one softmax over every action from the
whole frame stack (``joint``), or :class:`FactoredPolicyNet`'s rest-or-move times direction."""

# (width, kernel, stride) per conv layer
_CONVS = {
    ("nature", "full"): [(32, 8, 4), (64, 4, 2), (64, 3, 1)],
    ("nips", "full"): [(16, 8, 4), (32, 4, 2)],
    ("nature", "small frames"): [(32, 3, 1), (64, 3, 2), (64, 3, 1)],
    ("nips", "small frames"): [(16, 3, 1), (32, 3, 2)],
}


class NatureCNN(nn.Module):
    """The DQN torso of Mnih et al. (2015), sized for any square frame.

    Input ``[*B, C, S, S]`` (uint8 frames are scaled to ``[0, 1]``), output ``[*B, out_features]``.
    For ``S = 84`` it is exactly the Nature network: 32x8x8/4, 64x4x4/2, 64x3x3/1, then 512 units.
    Smaller frames (the CPU profiles) keep the layer widths with kernels and strides scaled down
    so that the feature map stays at least 1x1.

    ``layout="nips"`` builds the first DQN's smaller torso instead (Mnih et al., 2013: 16x8x8/4,
    32x4x4/2, then 256 units in that paper): an update costs about 2.4 times less on a CPU, which
    is what lets the Gopher ``cpu`` profile train its teacher here.

    Args:
        in_channels: stacked frames ``C``.
        frame_size: the frame side ``S``.
        out_features: width of the last hidden layer. Default 512.
        dropout: dropout after the hidden layer (the paper's student uses 0.5). Default 0.
        layout: ``"nature"`` (default) or ``"nips"``, see :data:`CNN_LAYOUTS`.
    """

    def __init__(
        self,
        in_channels: int,
        frame_size: int,
        *,
        out_features: int = 512,
        dropout: float = 0.0,
        layout: str = "nature",
    ) -> None:
        super().__init__()
        if layout not in CNN_LAYOUTS:
            raise ValueError(f"layout must be one of {CNN_LAYOUTS}, got {layout!r}")
        convs = _CONVS[layout, "full" if frame_size >= 36 else "small frames"]
        layers: list[nn.Module] = []
        channels = in_channels
        for width, kernel, stride in convs:
            layers += [nn.Conv2d(channels, width, kernel, stride), nn.ReLU()]
            channels = width
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, in_channels, frame_size, frame_size)).shape[-1]
        self.head = nn.Sequential(nn.Linear(flat, out_features), nn.ReLU(), nn.Dropout(dropout))
        self.out_features = out_features

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames.float() / 255.0 if not frames.is_floating_point() else frames
        batch = x.shape[:-3]
        x = self.convs(x.reshape(-1, *x.shape[-3:]))
        return self.head(x).reshape(*batch, self.out_features)


class _FloatMLP(nn.Module):
    """torchrl's :class:`~torchrl.modules.MLP` (ReLU) on inputs cast to float.

    Integer states (a game's coordinates) enter as they are stored. The MLP sits at ``net`` so
    that the weights keep the names ``net.<i>.weight`` that saved runs hold. torchrl places the
    dropout after each hidden ``Linear`` and before its ReLU; for ReLU that is the same function
    as dropout after it (``relu(m * x) = m * relu(x)`` for a mask scaled by ``m >= 0``), with the
    same mask drawn, and ``dropout=0`` builds no dropout layer, so the layer indices stay those of
    ``Linear -> ReLU (-> Dropout)`` blocks.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        hidden: Sequence[int],
        *,
        dropout: float = 0.0,
        activation_class: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        self.net = MLP(
            in_features=in_features,
            out_features=out_features,
            num_cells=[int(size) for size in hidden],
            activation_class=activation_class,
            dropout=dropout or None,
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.float())


class DiscretePolicyNet(nn.Module):
    """Action logits (or Q-values) from frames or a vector state.

    ``obs_shape`` of length 3 ``(C, S, S)`` builds a :class:`NatureCNN` torso, length 1 an MLP.
    The student of the paper is this network with ``dropout=0.5``; the DQN teacher uses it with
    no dropout, its outputs read as Q-values. ``cnn`` picks the frame torso's layout
    (:data:`CNN_LAYOUTS`); vector states ignore it.

    ``dueling=True`` (Q-values only) ends in the two streams of a dueling network (Wang et al.,
    2016), torchrl's :class:`~torchrl.modules.models.models.DuelingMlpDQNet`:
    ``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')``, each stream one linear layer on the last
    hidden layer. For a vector state its feature network is the ``hidden`` stack; for frames it is
    one more ``hidden[-1]``-wide layer after the conv torso.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        n_actions: int,
        *,
        hidden: Sequence[int] = (256, 256),
        dropout: float = 0.0,
        cnn: str = "nature",
        dueling: bool = False,
    ) -> None:
        super().__init__()
        obs_shape = tuple(int(s) for s in obs_shape)
        if dueling and dropout:
            raise ValueError(f"dueling is a Q-network head: it takes no dropout, got {dropout}")
        if len(obs_shape) == 3:
            if obs_shape[1] != obs_shape[2]:
                raise ValueError(f"frames must be square [C, S, S], got {obs_shape}")
            torso = NatureCNN(
                obs_shape[0], obs_shape[1], out_features=hidden[-1], dropout=dropout, layout=cnn
            )
            head = (
                _dueling_head(torso.out_features, [], torso.out_features, n_actions)
                if dueling
                else nn.Linear(torso.out_features, n_actions)
            )
            self.net = nn.Sequential(torso, head)
        elif len(obs_shape) == 1:
            if dueling:
                self.net = _FloatInput(
                    _dueling_head(obs_shape[0], hidden[:-1], hidden[-1], n_actions)
                )
            else:
                self.net = _FloatMLP(obs_shape[0], n_actions, hidden, dropout=dropout)
        else:
            raise ValueError(f"obs_shape must be (C, S, S) frames or (D,) vectors, got {obs_shape}")
        self.obs_shape = obs_shape

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.net(observation)


class KeypointTorso(nn.Module):
    r"""Where things are in a frame relative to each other: a spatial soft-argmax over learned
    feature maps, read as differences of positions.

    Two 3x3 convolutions at full resolution give ``keypoints`` feature maps :math:`f_k`. Each map
    is standardised over its pixels (:math:`z_k = (f_k - \bar f_k) / \sigma(f_k)`), becomes a
    probability map :math:`p_k = \mathrm{softmax}_{ij}(e^{\beta} z_{kij})` (:math:`\beta` learned,
    0 at first) and is read as its expected position
    :math:`(\sum_{ij} p_{kij} x_j, \sum_{ij} p_{kij} y_i)` on a ``[-1, 1]`` grid, a spatial
    soft-argmax (Levine et al., 2016, "End-to-end training of deep visuomotor policies"). An MLP
    (``hidden``, ReLU, dropout after each hidden layer) reads the differences of every pair of
    positions, ``keypoints * (keypoints - 1)`` numbers.

    A policy of the form "step toward the goal" is then one function of a few differences, the
    same on every cell, where a conv torso ending in a dense layer has to learn it anew for each
    pair of cells, and answers at random on pairs its data rarely holds (an arena's corners).
    The standardisation makes a small object on a plain background stand out by many standard
    deviations from the first update, so the soft-argmax is sharp before the convolutions grow.

    Input ``[*B, C, S, S]`` (uint8 frames are scaled to ``[0, 1]``), output ``[*B, out_features]``.

    Args:
        in_channels: frames ``C``.
        out_features: outputs of the MLP.
        hidden: the MLP's hidden widths.
        keypoints: feature maps, each one position. Default 8.
        dropout: dropout after each hidden layer of the MLP.
    """

    def __init__(
        self,
        in_channels: int,
        out_features: int,
        *,
        hidden: Sequence[int] = (256,),
        keypoints: int = 8,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        if keypoints < 2:
            raise ValueError(
                f"keypoints must be >= 2 (it reads their differences), got {keypoints}"
            )
        self.convs = nn.Sequential(
            nn.Conv2d(in_channels, keypoints, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(keypoints, keypoints, 3, padding=1),
        )
        self.log_scale = nn.Parameter(torch.zeros(()))
        self.mlp = _FloatMLP(keypoints * (keypoints - 1), out_features, hidden, dropout=dropout)
        self.out_features = out_features

    def positions(self, frames: torch.Tensor) -> torch.Tensor:
        """The keypoints' expected positions ``[*B, 2 * keypoints]``: every x, then every y."""
        x = frames.float() / 255.0 if not frames.is_floating_point() else frames
        batch, (height, width) = x.shape[:-3], x.shape[-2:]
        maps = self.convs(x.reshape(-1, *x.shape[-3:])).flatten(2)  # [N, K, H * W]
        n, k = maps.shape[:2]
        z = (maps - maps.mean(-1, keepdim=True)) / (maps.std(-1, keepdim=True) + 1e-5)
        p = (z * self.log_scale.exp()).softmax(-1).view(n, k, height, width)
        xs = torch.linspace(-1.0, 1.0, width, device=x.device)
        ys = torch.linspace(-1.0, 1.0, height, device=x.device)
        coords = torch.cat([(p.sum(-2) * xs).sum(-1), (p.sum(-1) * ys).sum(-1)], dim=-1)
        return coords.reshape(*batch, 2 * k)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        coords = self.positions(frames)
        k = coords.shape[-1] // 2
        i, j = torch.triu_indices(k, k, offset=1, device=coords.device)
        xs, ys = coords[..., :k], coords[..., k:]
        return self.mlp(torch.cat([xs[..., i] - xs[..., j], ys[..., i] - ys[..., j]], dim=-1))


class FactoredPolicyNet(nn.Module):
    r"""A student whose action distribution factors into *when* to move and *where*.

    * The timing head, a :class:`NatureCNN` (``cnn`` layout, ``hidden[-1]`` wide) over the whole
      stack ``[C, S, S]``, gives :math:`p_{rest}(s)`, the probability of the rest action (one
      logit, a sigmoid).
    * The direction head, a :class:`KeypointTorso` over the last frame ``[1, S, S]`` only, gives
      a softmax :math:`d(s)` over the other ``n_actions - 1`` actions.

    .. math::

        \pi(\text{rest}|s) = p_{rest}(s), \qquad
        \pi(m|s) = (1 - p_{rest}(s))\, d_m(s) \quad (m \neq \text{rest})

    A joint softmax over a stack of frames can take its direction from the motion the frames
    show rather than from where the goal is: it copies the demonstrator's last move (a causal
    confusion), and with no motion to copy, on the first move after a rest, it guesses. Here the
    direction sees no motion, only where things are, while the decision to start or stop still
    sees the whole history it needs (how long the goal has been in sight).

    The output is :math:`\log \pi(a|s)` over all ``n_actions`` in the action order: normalised
    logits, so a softmax, a log-softmax, a cross-entropy and an argmax read them as they read
    :class:`DiscretePolicyNet`'s logits.

    Args:
        obs_shape: ``(C, S, S)`` stacked frames, the newest last (torchrl's ``CatFrames``).
        n_actions: number of actions, at least 2.
        rest_action: index of the action the timing head owns (the Apple game's rest, an
            Atari game's NOOP).
        hidden: the timing torso's width is ``hidden[-1]``; the direction MLP's hidden widths.
        dropout: dropout after the hidden layers of both heads.
        cnn: the timing torso's layout (:data:`CNN_LAYOUTS`).

    Raises:
        ValueError: ``obs_shape`` is not square frames, ``n_actions < 2`` or ``rest_action`` is
            not an action index.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        n_actions: int,
        *,
        rest_action: int,
        hidden: Sequence[int] = (512,),
        dropout: float = 0.0,
        cnn: str = "nature",
    ) -> None:
        super().__init__()
        obs_shape = tuple(int(s) for s in obs_shape)
        if len(obs_shape) != 3 or obs_shape[1] != obs_shape[2]:
            raise ValueError(
                "the factored student head reads stacked frames [C, S, S] (its direction head "
                f"sees the last frame only), got observation shape {obs_shape}"
            )
        if n_actions < 2:
            raise ValueError(f"the factored student head needs n_actions >= 2, got {n_actions}")
        if isinstance(rest_action, bool) or not 0 <= int(rest_action) < n_actions:
            raise ValueError(
                f"rest_action must be an action index in [0, {n_actions}), got {rest_action!r}"
            )
        channels, size = obs_shape[0], obs_shape[1]
        width = hidden[-1]
        self.timing = nn.Sequential(
            NatureCNN(channels, size, out_features=width, dropout=dropout, layout=cnn),
            nn.Linear(width, 1),
        )
        self.direction = KeypointTorso(1, n_actions - 1, hidden=hidden, dropout=dropout)
        self.obs_shape = obs_shape
        self.n_actions = n_actions
        self.rest_action = int(rest_action)
        # Saved with the weights, so that a trained student can be rebuilt from its file alone
        # (see saved_rest_action); forward reads the Python int.
        self.register_buffer("rest_index", torch.tensor(self.rest_action))

    @staticmethod
    def saved_rest_action(state_dict: Mapping[str, torch.Tensor]) -> int | None:
        """The ``rest_action`` a saved factored network was built with (``None`` when the state
        dict holds no factored network, or one saved before the index was kept with it)."""
        for key, value in state_dict.items():
            if key == "rest_index" or key.endswith(".rest_index"):
                return int(value)
        return None

    def _load_from_state_dict(
        self,
        state_dict: dict,
        prefix: str,
        local_metadata: dict,
        strict: bool,
        missing_keys: list[str],
        unexpected_keys: list[str],
        error_msgs: list[str],
    ) -> None:
        key = prefix + "rest_index"
        if key not in state_dict:
            # weights saved before the index was kept with them: the built one stands
            state_dict[key] = self.rest_index.clone()
        elif int(state_dict[key]) != self.rest_action:
            # reported by load_state_dict with its own mismatches
            error_msgs.append(
                f"the weights were trained with rest_action={int(state_dict[key])}, but this "
                f"network was built with rest_action={self.rest_action}"
            )
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        rest_logit = self.timing(observation)  # [*B, 1]
        direction = self.direction(observation[..., -1:, :, :]).log_softmax(-1)
        log_move = F.logsigmoid(-rest_logit) + direction
        r = self.rest_action
        return torch.cat([log_move[..., :r], F.logsigmoid(rest_logit), log_move[..., r:]], -1)


def _dueling_head(
    in_features: int, hidden: Sequence[int], features: int, n_actions: int
) -> DuelingMlpDQNet:
    return DuelingMlpDQNet(
        n_actions,
        mlp_kwargs_feature={
            "in_features": in_features,
            "num_cells": [int(size) for size in hidden],
            "out_features": features,
            "activation_class": nn.ReLU,
        },
        mlp_kwargs_output={"depth": 0, "in_features": features},
    )


class _FloatInput(nn.Module):
    """``module`` on inputs cast to float (integer states enter as they are stored)."""

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.net = module

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.float())


@torch.no_grad()
def normc_(linear: nn.Linear, std: float = 1.0) -> nn.Linear:
    """OpenAI Baselines' ``normc_initializer``, in place: Gaussian weights with each output
    unit's row scaled to norm ``std``, and zero biases. Baselines' MLP policy starts its hidden
    layers and value head at ``std=1`` and the action mean's layer at ``std=0.01``, so every
    first action is near the mean of the action's range."""
    weight = torch.randn_like(linear.weight)
    linear.weight.copy_(weight * (std / weight.norm(dim=1, keepdim=True)))
    if linear.bias is not None:
        linear.bias.zero_()
    return linear


class ObservationNormalizer(nn.Module):
    """``clip((x - mean) / max(std, min_std), -clip, clip)`` with a running mean and standard
    deviation: OpenAI Baselines' GAIL observation filter (``RunningMeanStd`` in front of its MLP
    policy, value function and discriminator).

    The statistics are torchrl's :class:`~torchrl.envs.transforms.RunningMeanStd` buffers, so they
    travel in ``state_dict`` (checkpoints, saved policies) and to a collector's copy of the
    weights. They change only through :meth:`update`, which the trainer calls with the data the
    network is about to learn from; the forward pass never updates them, so evaluation and the
    trust region see a fixed function. ``min_std`` is Baselines' floor (``std`` at least
    ``sqrt(1e-2)``): an input that never varies, such as a sensor at its limit, stays near 0
    instead of being scaled up by ``1 / 1e-4``.

    Args:
        size: the observation's size (the last dimension).
        clip: bound on the normalised values (Baselines' policy: 5); ``None``: no bound
            (Baselines' discriminator).
        min_std: the smallest standard deviation divided by.
    """

    def __init__(self, size: int, *, clip: float | None = None, min_std: float = 0.1) -> None:
        super().__init__()
        if clip is not None and not clip > 0:
            raise ValueError(f"ObservationNormalizer: clip must be > 0 or None, got {clip!r}")
        if not min_std > 0:
            raise ValueError(f"ObservationNormalizer: min_std must be > 0, got {min_std!r}")
        self.stats = RunningMeanStd((int(size),))
        self.clip = clip
        self.min_std = float(min_std)

    @torch.no_grad()
    def update(self, observations: torch.Tensor) -> None:
        """Adds ``observations`` (``[*B, size]``) to the running mean and variance."""
        self.stats.update(observations.reshape(-1, self.stats.mean.shape[-1]))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        std = self.stats.var.sqrt().clamp_min(self.min_std)
        out = (observation.float() - self.stats.mean) / std
        return out if self.clip is None else out.clamp(-self.clip, self.clip)


DISCRIMINATOR_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh}
"""The discriminator's hidden activations by name."""


class Discriminator(nn.Module):
    """GAIL discriminator ``f_w(s, a)``: raw logit ``[*B, 1]``, positive = expert-like.

    With ``normalize_observations`` the observation passes an :class:`ObservationNormalizer`
    (no clip, as Baselines' ``TransitionClassifier``) at ``obs_norm`` before it meets the action.

    ``activation`` names the hidden layers' activation (:data:`DISCRIMINATOR_ACTIVATIONS`).
    Baselines' ``TransitionClassifier`` uses ``"tanh"``: each hidden unit is bounded, so far from
    the data the logit levels off at most ``sum |w_out| + |b_out|`` from zero. With ``"relu"``
    the logit is piecewise linear and keeps growing along any direction it grows at the data's
    edge, and so does the reward ``-log(1 - D)``, say for speeds beyond any demonstrated.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: Sequence[int] = (100, 100),
        *,
        normalize_observations: bool = False,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        if activation not in DISCRIMINATOR_ACTIVATIONS:
            raise ValueError(
                f"Discriminator: activation must be one of {sorted(DISCRIMINATOR_ACTIVATIONS)}, "
                f"got {activation!r}"
            )
        self.net = _FloatMLP(
            obs_dim + action_dim,
            1,
            hidden,
            activation_class=DISCRIMINATOR_ACTIVATIONS[activation],
        )
        # Only present when on, so the weights of a discriminator without it keep their names.
        if normalize_observations:
            self.obs_norm = ObservationNormalizer(obs_dim)

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        observation = observation.float()
        if hasattr(self, "obs_norm"):
            observation = self.obs_norm(observation)
        return self.net(torch.cat([observation, action.float()], -1))
