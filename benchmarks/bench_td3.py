"""Cost of one TD3ALIX update, eager and compiled, float32 and fast path, against the same agent
without a regulariser, a hand-written plain-PyTorch DrQ-v2 update of the same networks and stock SB3 TD3.

    python benchmarks/bench_td3.py [--env dmc-cheetah-run] [--rows eager,fast,compiled,compiled-fast]
                                   [--batch 256] [--repeats 5] [--hidden-dim 1024] [--device cpu]
                                   [--no-retain]

Every agent trains on the observation and action spaces of ``--env`` (dmc-cheetah-run: 9x84x84
pixels, 6-d actions; ``pixel-reach`` for a cheap run) from a replay of the same size filled with
random transitions (episodes of 100 steps); updates are interleaved round-robin so machine noise
hits all alike, and each timed call is 2 updates (SB3 TD3 updates its actor every second step).
Rows, chosen by ``--rows`` (:data:`VARIANTS`; default all):

* ``td3_alix`` / ``td3_noaug`` in each chosen variant: ``eager`` (float32), ``fast`` (the fast
  path: ``precision="bf16"``, ``channels_last=True``), ``compiled`` (``compile=True``, float32) and
  ``compiled-fast`` (both). ``td3_noaug`` evaluates both Q heads as one batched ensemble
  (``q_heads="ensemble"``), as does ``td3_alix`` (its preset's).
* with ``eager``, ``plain PyTorch DrQ-v2``: :func:`plain_update`, no SB3: the same conv encoder
  without a regulariser, trunks ``Linear -> LayerNorm -> Tanh``, actor, both Q heads as one
  ``baddbmm`` ensemble, Adam, 3-step TD target, Polyak-averaged critic target; its batch is
  gathered from numpy arrays of episode frames (DrQ-v2's replay layout) and copied to the device;
  and ``SB3 TD3('CnnPolicy')``: stock SB3 (NatureCNN, 400-300 heads, 1-step target; not on
  pixel-reach's 32x32 images, below NatureCNN's 36).

Prints ms per update (median) with the ratio to ``td3_noaug`` (float32; else the first variant) and
the dispatches per update (:func:`timing.dispatches`: top-level aten ops, and the kernels compiled
graphs launch), counted on one call after the warm-up; then each compiled row's first call
(compiling included), in seconds; then the targets (:data:`TARGETS`) whose rows ran. The allocator setting of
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
from timing import (
    allocator_setting,
    check_positive,
    dispatches,
    machine,
    print_ratio_table,
    print_targets,
    synced,
)
from torch import nn

import sb3_alix.envs  # noqa: F401
from sb3_alix.layers import device_form
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug

EPISODE = 100  # steps per episode of the random replay
FILLED = 600  # transitions in every replay
NATURE_CNN_MIN = 36  # the smallest image SB3's NatureCNN (8x8/4, 4x4/2, 3x3/1 convs) takes
FAST = dict(precision="bf16", channels_last=True)
COMPILED = dict(compile=True)
VARIANTS = {  # --rows name: (the rows' name after the agent's, the agent's switches)
    "eager": ("float32", {}),
    "fast": ("bf16 + channels_last", FAST),
    "compiled": ("compiled float32", COMPILED),
    "compiled-fast": ("compiled bf16 + channels_last", {**COMPILED, **FAST}),
}
TARGETS = (  # (what is compared: "ms" or "dispatches", row, over row, bound on the ratio of the rows')
    ("ms", "td3_alix bf16 + channels_last", "td3_alix float32", 0.65),
    ("ms", "td3_alix float32", "td3_noaug float32", 1.15),
    ("ms", "td3_noaug float32", "plain PyTorch DrQ-v2", 1.00),
    ("ms", "td3_alix compiled float32", "td3_alix float32", 0.80),
    ("ms", "td3_alix compiled float32", "td3_noaug compiled float32", 1.10),
    ("dispatches", "td3_alix compiled float32", "td3_alix float32", 0.25),
    ("dispatches", "td3_alix float32", "td3_noaug float32", 1.30),
)


def target_name(what: str, row: str, over: str) -> str:
    return f"{'dispatches: ' if what == 'dispatches' else ''}{row} / {over}"


def targets(measured: dict[str, dict[str, float]]) -> list[tuple[str, float, str, float]]:
    """The :data:`TARGETS` whose rows ran, as ``print_targets`` takes them; ``measured``: per row, the
    median seconds (``"ms"``) and the dispatches per update (``"dispatches"``)."""
    return [
        (target_name(what, row, over), measured[what][row] / measured[what][over], "<=", bound)
        for what, row, over, bound in TARGETS
        if row in measured[what] and over in measured[what]
    ]


def rows(text: str) -> tuple[str, ...]:
    """``--rows``: a comma list of :data:`VARIANTS` names."""
    names = tuple(text.split(","))
    if any(name not in VARIANTS for name in names) or len(set(names)) < len(names):
        raise argparse.ArgumentTypeError(
            f"must be a comma list of distinct {', '.join(VARIANTS)}, got {text!r}"
        )
    return names


def env_id(text: str) -> str:
    """``--env``: a registered gymnasium id."""
    if text not in gym.registry:
        raise argparse.ArgumentTypeError(
            f"must be a registered env id (dmc-cheetah-run, pixel-reach...), got {text!r}"
        )
    return text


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
def sb3_agents(
    env: gym.Env, batch: int, hidden_dim: int, device: str, variants: tuple[str, ...]
) -> dict[str, object]:
    """``td3_alix`` and ``td3_noaug`` in each of ``variants``, then with ``eager`` SB3's TD3 (on images
    NatureCNN takes; else one line printed)."""
    common = dict(buffer_size=1000, learning_starts=0, batch_size=batch, seed=0, device=device)
    alix = dict(common, policy_kwargs=dict(hidden_dim=hidden_dim))
    noaug = dict(common, policy_kwargs=dict(hidden_dim=hidden_dim, q_heads="ensemble"))
    agents: dict[str, object] = {}
    for key, cls, kwargs in (("td3_alix", TD3ALIX, alix), ("td3_noaug", TD3NoAug, noaug)):
        for variant in variants:
            label, switches = VARIANTS[variant]
            agents[f"{key} {label}"] = cls("CnnPolicy", env, **kwargs, **switches)
    if "eager" not in variants:
        return agents
    if min(env.observation_space.shape[1:]) >= NATURE_CNN_MIN:
        agents["SB3 TD3('CnnPolicy')"] = TD3("CnnPolicy", env, **common)
    else:
        print(f"SB3 TD3('CnnPolicy') skipped: its NatureCNN needs images of >= {NATURE_CNN_MIN} px")
    return agents


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, checked (``argv``: ``sys.argv[1:]`` if ``None``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", type=env_id, default="dmc-cheetah-run", help="its spaces (dmc-cheetah-run)")
    parser.add_argument(
        "--rows", type=rows, default=tuple(VARIANTS), help=f"comma list of {', '.join(VARIANTS)}"
    )
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--hidden-dim", type=int, default=1024, help="actor and Q MLP width (1024)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--no-retain", action="store_true", help="keep glibc's default allocator setting")
    args = parser.parse_args(argv)
    check_positive(parser, args, "batch", "repeats", "hidden_dim")
    return args


def print_cuda_form_dispatches(env: gym.Env, args: argparse.Namespace, eager: float) -> None:
    """The dispatches of a compiled td3_alix update in CUDA's mixing form (``layers.device_form``), counted
    on this CPU: what a CUDA update compiles (the conv stack with its mixing too), before CUDA graphs
    turn each compiled graph's kernels into one launch."""
    with device_form():
        model = sb3_agents(env, args.batch, args.hidden_dim, "cpu", ("compiled",))[
            "td3_alix compiled float32"
        ]
        fill(model, FILLED, np.random.default_rng(0))
        model.set_logger(configure(None, [""]))
        model.train(gradient_steps=2, batch_size=args.batch)  # compiles
        count = dispatches(lambda: model.train(gradient_steps=2, batch_size=args.batch)) / 2
    print(
        f"td3_alix compiled float32 in CUDA's mixing form, counted here: {count:.0f} dispatches per update, "
        f"{count / eager:.2f}x eager td3_alix's"
    )


def main() -> None:
    args = arguments()
    allocator = allocator_setting(retain=not args.no_retain)
    th.manual_seed(0)
    env = gym.make(args.env)
    agents = sb3_agents(env, args.batch, args.hidden_dim, args.device, args.rows)
    calls: dict[str, Callable[[], None]] = {}
    for name, model in agents.items():
        fill(model, FILLED, np.random.default_rng(0))
        model.set_logger(configure(None, [""]))
        # SB3 TD3 updates its actor every policy_delay=2 critic updates: time 2 of its steps
        # per 2 of ours so both include the same number of actor updates
        calls[name] = lambda model=model: model.train(gradient_steps=2, batch_size=args.batch)
    if "eager" in args.rows:
        rng = np.random.default_rng(0)
        shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
        plain = PlainDrQV2(shape, action_dim, args.hidden_dim).to(args.device)
        replay = EpisodeReplay(FILLED // EPISODE, shape, action_dim, rng)
        calls["plain PyTorch DrQ-v2"] = lambda: [
            plain_update(plain, replay, args.batch, args.device) for _ in range(2)
        ]

    first = {name: synced(args.device, call) for name, call in calls.items()}  # warm-up; compiles
    counts = {name: dispatches(call) / 2 for name, call in calls.items()}
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(args.repeats):
        for name, call in calls.items():
            times[name].append(synced(args.device, call) / 2)
    title = (
        f"ms and dispatches per update, {args.env}'s spaces, batch {args.batch}, MLPs {args.hidden_dim} "
        f"wide, {machine(args.device)}; {allocator}"
    )
    baseline = "td3_noaug float32" if "eager" in args.rows else f"td3_noaug {VARIANTS[args.rows[0]][0]}"
    print_ratio_table(title, times, baseline=baseline, label="agent", counts=counts)
    compiled = [name for name in calls if " compiled " in name]  # the names VARIANTS gives them
    if compiled:
        print()
        print("compile time: first call (2 updates, compiling included), s")
        for name in compiled:
            print(f"{name:<40}{first[name]:>8.1f}")
    if args.device == "cpu" and "compiled" in args.rows and "eager" in args.rows:
        print()
        print_cuda_form_dispatches(env, args, counts["td3_alix float32"])
    ms = {name: statistics.median(samples) for name, samples in times.items()}
    found = targets({"ms": ms, "dispatches": counts})
    if found:
        print()
        print_targets(found)


if __name__ == "__main__":
    main()
