"""Cost of one TD3ALIX update, float32 and fast path, against the same agent without a regulariser,
a hand-written plain-PyTorch DrQ-v2 update of the same networks and stock SB3 TD3.

    python benchmarks/bench_td3.py [--batch 256] [--repeats 5] [--hidden-dim 1024] [--device cpu]
                                   [--no-retain]

Every agent trains on 9x84x84 observations and 6-d actions (dmc-cheetah-run's spaces) from a replay
of the same size filled with random transitions (episodes of 100 steps); updates are interleaved
round-robin so machine noise hits all alike, and each timed call is 2 updates (SB3 TD3 updates its
actor every second step). Rows:

* ``td3_alix`` / ``td3_noaug``: float32, and the fast path (``precision="bf16"``,
  ``channels_last=True``; for ``td3_alix`` also each lever alone). ``td3_noaug`` evaluates both Q
  heads as one batched ensemble (``q_heads="ensemble"``), as does ``td3_alix`` (its preset's).
* ``plain PyTorch DrQ-v2``: :func:`plain_update`, no SB3: the same conv encoder without a
  regulariser, trunks ``Linear -> LayerNorm -> Tanh``, actor, both Q heads as one ``baddbmm``
  ensemble, Adam, 3-step TD target, Polyak-averaged critic target; its batch is gathered from numpy
  arrays of episode frames (DrQ-v2's replay layout) and copied to the device.
* ``SB3 TD3('CnnPolicy')``: stock SB3 (NatureCNN, 400-300 heads, 1-step target).

Prints ms per update with the ratio to float32 ``td3_noaug``, then the targets as ratios of median
times: fast-path ``td3_alix`` <= 0.65x float32 ``td3_alix``; float32 ``td3_alix`` <= 1.15x float32
``td3_noaug``; float32 ``td3_noaug`` <= 1.00x the plain-PyTorch update. The allocator setting of
:func:`sb3_alix.fast_path.retain_freed_memory` is applied first (``--no-retain``: glibc's default);
the header says which.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3 import TD3
from stable_baselines3.common.logger import configure
from timing import allocator_setting, check_positive, machine, print_ratio_table, print_targets, synced
from torch import nn

import sb3_alix.envs  # noqa: F401
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug

EPISODE = 100  # steps per episode of the random replay
FILLED = 600  # transitions in every replay
FAST = dict(precision="bf16", channels_last=True)
TARGETS = (  # (row, over row, bound on the ratio of their median times)
    ("td3_alix bf16 + channels_last", "td3_alix float32", 0.65),
    ("td3_alix float32", "td3_noaug float32", 1.15),
    ("td3_noaug float32", "plain PyTorch DrQ-v2", 1.00),
)


def fill(model, n: int, rng: np.random.Generator) -> None:
    """``n`` random transitions with a valid frame-stack structure, episodes of 100 steps."""
    space = model.observation_space
    frames = rng.integers(0, 256, size=(n + 3, 3, *space.shape[1:]), dtype=np.uint8)
    for t in range(n):
        start = t - t % EPISODE
        obs = np.concatenate([frames[max(start, t - k)] for k in (2, 1, 0)])
        next_obs = np.concatenate([frames[max(start, t + 1 - k)] for k in (2, 1, 0)])
        if t % EPISODE == 0:
            obs = np.concatenate([frames[t]] * 3)
            next_obs = np.concatenate([frames[t], frames[t], frames[t + 1]])
        action = rng.uniform(-1, 1, size=(1, *model.action_space.shape)).astype(np.float32)
        done = np.array([t % EPISODE == EPISODE - 1])
        infos = [{"TimeLimit.truncated": bool(done[0])}]
        model.replay_buffer.add(obs[None], next_obs[None], action, rng.random(1), done, infos)


# ----------------------------------------------------------------------------------------------
# A hand-written DrQ-v2 update of the same networks, plain PyTorch
# ----------------------------------------------------------------------------------------------
class Ensemble(nn.Module):
    """``members`` Linear layers evaluated as one ``baddbmm``: ``(m, B, in) -> (m, B, out)``."""

    def __init__(self, members: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(
            th.stack([nn.init.orthogonal_(th.empty(in_dim, out_dim)) for _ in range(members)])
        )
        self.bias = nn.Parameter(th.zeros(members, 1, out_dim))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)


def drq_trunk(in_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, out_dim), nn.LayerNorm(out_dim), nn.Tanh())


class Encoder(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for i, stride in enumerate((2, 1, 1, 1)):
            layers += [nn.Conv2d(channels if i == 0 else 32, 32, 3, stride=stride), nn.ReLU()]
        self.convs = nn.Sequential(*layers)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.convs(obs.float() / 255.0 - 0.5).flatten(1)


class Actor(nn.Module):
    def __init__(self, repr_dim: int, action_dim: int, features: int = 50, hidden: int = 1024) -> None:
        super().__init__()
        self.trunk = drq_trunk(repr_dim, features)
        self.policy = nn.Sequential(
            nn.Linear(features, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, action_dim),
        )

    def forward(self, h: th.Tensor) -> th.Tensor:
        return th.tanh(self.policy(self.trunk(h)))


class Critic(nn.Module):
    def __init__(self, repr_dim: int, action_dim: int, features: int = 50, hidden: int = 1024) -> None:
        super().__init__()
        self.trunk = drq_trunk(repr_dim, features)
        self.qs = nn.Sequential(
            Ensemble(2, features + action_dim, hidden),
            nn.ReLU(),
            Ensemble(2, hidden, hidden),
            nn.ReLU(),
            Ensemble(2, hidden, 1),
        )

    def forward(self, h: th.Tensor, action: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        x = th.cat([self.trunk(h), action], dim=1)
        qs = self.qs(x.expand(2, *x.shape))
        return qs[0], qs[1]


class PlainDrQV2(nn.Module):
    """Networks and optimizers of the plain update (orthogonal init as DrQ-v2, zero biases)."""

    def __init__(self, obs_shape: tuple[int, ...], action_dim: int, hidden: int, lr: float = 1e-4) -> None:
        super().__init__()
        self.encoder = Encoder(obs_shape[0])
        with th.no_grad():
            repr_dim = self.encoder(th.zeros(1, *obs_shape, dtype=th.uint8)).shape[1]
        self.actor = Actor(repr_dim, action_dim, hidden=hidden)
        self.critic = Critic(repr_dim, action_dim, hidden=hidden)
        for m in self.modules():
            if isinstance(m, nn.Linear | nn.Conv2d):
                gain = nn.init.calculate_gain("relu") if isinstance(m, nn.Conv2d) else 1.0
                nn.init.orthogonal_(m.weight, gain)
                nn.init.zeros_(m.bias)
        self.critic_target = Critic(repr_dim, action_dim, hidden=hidden)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.critic_opt = th.optim.Adam([*self.encoder.parameters(), *self.critic.parameters()], lr=lr)
        self.actor_opt = th.optim.Adam(self.actor.parameters(), lr=lr)


class EpisodeReplay:
    """DrQ-v2's replay layout: whole episodes of frames; a sample stacks the last 3 frames (the
    first one repeated before an episode's start) and sums an n-step reward."""

    def __init__(
        self, episodes: int, obs_shape, action_dim: int, rng: np.random.Generator, n: int = 3
    ) -> None:
        self.frames = rng.integers(0, 256, size=(episodes, EPISODE + 1, 3, *obs_shape[1:]), dtype=np.uint8)
        self.actions = rng.uniform(-1, 1, size=(episodes, EPISODE, action_dim)).astype(np.float32)
        self.rewards = rng.random((episodes, EPISODE)).astype(np.float32)
        self.rng, self.n, self.gamma = rng, n, 0.99

    def stack(self, episode: np.ndarray, step: np.ndarray) -> np.ndarray:
        steps = np.maximum(step[:, None] + np.arange(-2, 1), 0)  # (B, 3) frame indices
        stacked = self.frames[episode[:, None], steps]  # (B, 3, 3, H, W)
        return stacked.reshape(len(step), -1, *stacked.shape[-2:])

    def sample(self, batch: int, device: str):
        episode = self.rng.integers(0, len(self.frames), batch)
        step = self.rng.integers(0, EPISODE - self.n + 1, batch)
        discounts = self.gamma ** np.arange(self.n, dtype=np.float32)
        window = self.rewards[episode[:, None], step[:, None] + np.arange(self.n)]
        arrays = (
            self.stack(episode, step),
            self.actions[episode, step],
            (window * discounts).sum(1, keepdims=True),
            np.full((batch, 1), self.gamma**self.n, dtype=np.float32),
            self.stack(episode, step + self.n),
        )
        return tuple(th.as_tensor(a, device=device) for a in arrays)


def noisy(mean: th.Tensor, std: float, clip: float = 0.3) -> th.Tensor:
    """DrQ-v2's truncated normal sample (straight-through clamp into (-1, 1))."""
    action = mean + (th.randn_like(mean) * std).clamp(-clip, clip)
    return action - action.detach() + action.clamp(-1 + 1e-6, 1 - 1e-6).detach()


def plain_update(agent: PlainDrQV2, replay: EpisodeReplay, batch: int, device: str, std: float = 1.0) -> None:
    """One DrQ-v2 update (critic with the encoder, then the actor on detached features, then the EMA)."""
    obs, action, reward, discount, next_obs = replay.sample(batch, device)
    with th.no_grad():
        next_h = agent.encoder(next_obs)
        target = reward + discount * th.min(*agent.critic_target(next_h, noisy(agent.actor(next_h), std)))
    h = agent.encoder(obs)
    q1, q2 = agent.critic(h, action)
    critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
    agent.critic_opt.zero_grad(set_to_none=True)
    critic_loss.backward()
    agent.critic_opt.step()

    h = h.detach()
    actor_loss = -th.min(*agent.critic(h, noisy(agent.actor(h), std))).mean()
    agent.actor_opt.zero_grad(set_to_none=True)
    actor_loss.backward()
    agent.actor_opt.step()
    with th.no_grad():
        for param, target_param in zip(
            agent.critic.parameters(), agent.critic_target.parameters(), strict=True
        ):
            target_param.lerp_(param, 0.01)


# ----------------------------------------------------------------------------------------------
def sb3_agents(env: gym.Env, batch: int, hidden_dim: int, device: str) -> dict[str, object]:
    common = dict(buffer_size=1000, learning_starts=0, batch_size=batch, seed=0, device=device)
    alix = dict(common, policy_kwargs=dict(hidden_dim=hidden_dim))
    noaug = dict(common, policy_kwargs=dict(hidden_dim=hidden_dim, q_heads="ensemble"))
    return {
        "td3_alix float32": TD3ALIX("CnnPolicy", env, **alix),
        "td3_alix bf16 + channels_last": TD3ALIX("CnnPolicy", env, **alix, **FAST),
        "td3_alix bf16": TD3ALIX("CnnPolicy", env, **alix, precision="bf16"),
        "td3_alix channels_last": TD3ALIX("CnnPolicy", env, **alix, channels_last=True),
        "td3_noaug float32": TD3NoAug("CnnPolicy", env, **noaug),
        "td3_noaug bf16 + channels_last": TD3NoAug("CnnPolicy", env, **noaug, **FAST),
        "SB3 TD3('CnnPolicy')": TD3("CnnPolicy", env, **common),
    }


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, checked (``argv``: ``sys.argv[1:]`` if ``None``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--hidden-dim", type=int, default=1024, help="actor and Q MLP width (1024)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--no-retain", action="store_true", help="keep glibc's default allocator setting")
    args = parser.parse_args(argv)
    check_positive(parser, args, "batch", "repeats", "hidden_dim")
    return args


def main() -> None:
    args = arguments()
    allocator = allocator_setting(retain=not args.no_retain)
    th.manual_seed(0)
    env = gym.make("dmc-cheetah-run")
    agents = sb3_agents(env, args.batch, args.hidden_dim, args.device)
    calls: dict[str, Callable[[], None]] = {}
    for name, model in agents.items():
        fill(model, FILLED, np.random.default_rng(0))
        model.set_logger(configure(None, [""]))
        # SB3 TD3 updates its actor every policy_delay=2 critic updates: time 2 of its steps
        # per 2 of ours so both include the same number of actor updates
        calls[name] = lambda model=model: model.train(gradient_steps=2, batch_size=args.batch)
    rng = np.random.default_rng(0)
    plain = PlainDrQV2(env.observation_space.shape, env.action_space.shape[0], args.hidden_dim).to(
        args.device
    )
    replay = EpisodeReplay(FILLED // EPISODE, env.observation_space.shape, env.action_space.shape[0], rng)
    calls["plain PyTorch DrQ-v2"] = lambda: [
        plain_update(plain, replay, args.batch, args.device) for _ in range(2)
    ]

    times: dict[str, list[float]] = {name: [] for name in calls}
    for call in calls.values():
        synced(args.device, call)  # warm-up
    for _ in range(args.repeats):
        for name, call in calls.items():
            times[name].append(synced(args.device, call) / 2)
    title = (
        f"ms per update, batch {args.batch}, MLPs {args.hidden_dim} wide, {machine(args.device)}; {allocator}"
    )
    print_ratio_table(title, times, baseline="td3_noaug float32", label="agent")
    median = {name: statistics.median(samples) for name, samples in times.items()}
    print()
    print_targets(
        [(f"{row} / {over}", median[row] / median[over], "<=", bound) for row, over, bound in TARGETS]
    )


if __name__ == "__main__":
    main()
