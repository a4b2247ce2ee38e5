"""Networks of the paper's agents: the Nature-DQN CNN, the dropout student and the
discriminator, their vector torsos built on torchrl's MLP."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torchrl.modules import MLP
from torchrl.modules.models.models import DuelingMlpDQNet

CNN_LAYOUTS = ("nature", "nips")
"""The conv stacks :class:`NatureCNN` builds: Mnih et al.'s 2015 (Nature) and 2013 (NIPS) DQN."""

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
    ) -> None:
        super().__init__()
        self.net = MLP(
            in_features=in_features,
            out_features=out_features,
            num_cells=[int(size) for size in hidden],
            activation_class=nn.ReLU,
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


class Discriminator(nn.Module):
    """GAIL discriminator ``f_w(s, a)``: raw logit ``[*B, 1]``, positive = expert-like."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: Sequence[int] = (100, 100)) -> None:
        super().__init__()
        self.net = _FloatMLP(obs_dim + action_dim, 1, hidden)

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation.float(), action.float()], -1))
