"""Why a TORCS run's students steer as they do: ``python scripts/torcs_steering_diagnosis.py RUN``.

For each agent's evaluation rollouts (``RUN/rollouts/*``): mean |steer|, the share of steps
beyond 0.9 and the mean step-to-step change. Then each GAIL student's deterministic steering on
the human proxy's recorded states (open loop: the proxy's states change smoothly, so a jumpy
answer there is the policy's own, not a closed loop's), and which of the 65 features carry its
step-to-step changes: the mean of |dsteer/dx_i * (x_i(t+1) - x_i(t))| summed over each group
of features (a first-order attribution).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
import yaml
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from hybrid_torchrl.algorithms.gail import GAILConfig
from hybrid_torchrl.data.dataset import ExpertDataset
from hybrid_torchrl.modules import deterministic_policy, make_gail_policy

# The paper's 65 features (hybrid_torchrl/envs/torcs/env.py), by group.
GROUPS = {
    "angle": [0],
    "track": list(range(1, 20)),
    "trackPos": [20],
    "speed": [21, 22, 23],
    "wheelSpin": [24, 25, 26, 27],
    "rpm": [28],
    "opponents": list(range(29, 65)),
}


class _Specs:
    """An env's specs alone: what make_gail_policy reads."""

    def __init__(self, obs_dim: int, action_dim: int) -> None:
        self.observation_spec = Composite(observation=Unbounded((obs_dim,)))
        self.action_spec_unbatched = Bounded(-1.0, 1.0, (action_dim,))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a TORCS run folder made by `reproduce`")
    run = parser.parse_args().run
    for agent in sorted(p.name for p in (run / "rollouts").iterdir()):
        rollouts = ExpertDataset.open(run / "rollouts" / agent, verify=False).td
        steer = rollouts["action"][..., 0].float()
        same = ~rollouts.get(("next", "done")).reshape(-1)[:-1]
        print(
            f"{agent:12s} rollouts: |steer| {steer.abs().mean():.3f}, "
            f"beyond 0.9 {(steer.abs() > 0.9).float().mean():.3f}, "
            f"step-to-step {(steer[1:] - steer[:-1]).abs()[same].mean():.3f}"
        )

    config = GAILConfig(**yaml.safe_load((run / "config.yaml").read_text())["gail"])
    proxy = ExpertDataset.open(run / "rollouts" / "human_proxy", verify=False).td
    obs, steer = proxy["observation"].float(), proxy["action"][..., 0].float()
    same = ~proxy.get(("next", "done")).reshape(-1)[:-1]  # consecutive steps of one episode
    dx = (obs[1:] - obs[:-1])[same]
    print(
        f"human_proxy  its own steering on its states: |steer| {steer.abs().mean():.3f}, "
        f"step-to-step {(steer[1:] - steer[:-1]).abs()[same].mean():.3f}"
    )
    for student in ("gail", "hybrid"):
        weights = run / "students" / student / "policy.pt"
        if not weights.is_file():
            continue
        policy = make_gail_policy(
            _Specs(obs.shape[-1], proxy["action"].shape[-1]),
            config.policy_hidden,
            normalize_observations=config.normalize_observations,
            distribution=config.policy_distribution,
        )
        policy.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        acted = deterministic_policy(policy)(TensorDict({"observation": obs}, [obs.shape[0]]))
        action = acted["action"][..., 0]
        change = (action[1:] - action[:-1]).abs()[same]
        corr = torch.corrcoef(torch.stack([action, steer]))[0, 1]
        print(
            f"{student:12s} on the proxy's states: |steer| {action.abs().mean():.3f}, "
            f"step-to-step {change.mean():.3f}, correlation with the proxy's steer {corr:.2f}"
        )
        x = obs[:-1][same].clone().requires_grad_(True)
        loc = policy.module[0].module(x)[0][..., 0]
        (jacobian,) = torch.autograd.grad(loc.sum(), x)
        share = (jacobian * dx).abs()
        print(
            "             step-to-step change carried by: "
            + ", ".join(f"{k} {share[:, v].sum(-1).mean():.3f}" for k, v in GROUPS.items())
        )
    print(
        "             the features' own mean step-to-step change: "
        + ", ".join(f"{k} {dx[:, v].abs().sum(-1).mean():.3f}" for k, v in GROUPS.items())
    )


if __name__ == "__main__":
    main()
