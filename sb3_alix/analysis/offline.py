"""The paper's offline "self-overfitting" experiment (section 3.2, Table 2, Figures 2, 3 and 7).

1. Collect ``transitions`` steps of a uniform random policy on ``dmc-cheetah-run`` (pixels and
   proprioceptive states; cached, :mod:`sb3_alix.analysis.dataset`).
2. Policy evaluation: ``eval_steps`` SGD steps of SARSA for the data's policy
   (:mod:`sb3_alix.analysis.agents`), logging the fixed-batch curves every ``log_every`` steps
   (:mod:`sb3_alix.analysis.measurements`).
3. Policy improvement: ``improve_steps`` SGD steps of an actor against the frozen critic.
4. The actor's return on the real env, ``eval_episodes`` episodes per seed.

For each seed every agent starts from the same networks and sees the same minibatches in the same
order (appendix B.1). Outputs: :mod:`sb3_alix.analysis.report`. Command::

    python -m sb3_alix.analysis.offline                      # reduced scale (CPU, < 30 min)
    python -m sb3_alix.analysis.offline --paper-scale --device cuda
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch as th

from sb3_alix.analysis.agents import AGENTS, AgentData, OfflineAgent
from sb3_alix.analysis.dataset import DataSettings, OfflineDataset, load_or_collect
from sb3_alix.analysis.measurements import CriticProbe, fixed_batch_indices
from sb3_alix.analysis.report import write_outputs
from sb3_alix.extractors import ALIXCnn


@dataclass(frozen=True)
class OfflineConfig:
    """The experiment's settings; the defaults are the reduced (2-core CPU) scale."""

    scale: str = "reduced"
    transitions: int = 5_000
    eval_steps: int = 1_000
    improve_steps: int = 1_000
    batch_size: int = 32
    seeds: tuple[int, ...] = (0, 1)
    image_size: int = 48
    fast_render: bool = True
    eval_episodes: int = 2
    log_every: int = 100
    fixed_batch: int = 256
    agents: tuple[str, ...] = tuple(AGENTS)
    episode_seconds: float | None = None
    data_seed: int = 0
    gamma: float = 0.99
    lr: float = 1e-4
    tau: float = 0.01
    actor_std: float = 0.1
    hidden_dim: int = 1024
    device: str = "auto"

    def data_settings(self) -> DataSettings:
        return DataSettings(
            transitions=self.transitions,
            image_size=self.image_size,
            fast_render=self.fast_render,
            episode_seconds=self.episode_seconds,
            seed=self.data_seed,
        )


# Section 3.2 / appendix B.1 with DrQ-v2's batch: mid-points of "10-20k" and "5-10k" SGD steps.
PAPER_SCALE = dict(
    scale="paper",
    transitions=15_000,
    eval_steps=15_000,
    improve_steps=7_500,
    batch_size=256,
    seeds=(0, 1, 2, 3),
    image_size=84,
    fast_render=False,
    eval_episodes=10,
    log_every=500,
)


def resolve_device(device: str) -> th.device:
    return th.device(
        "cuda" if device == "auto" and th.cuda.is_available() else "cpu" if device == "auto" else device
    )


def ordered_agents(names: tuple[str, ...]) -> tuple[str, ...]:
    """``names`` in Table 2's order; the pre-trained frozen CNN needs the augmented agent."""
    unknown = set(names) - set(AGENTS)
    if unknown:
        raise ValueError(f"unknown agents {sorted(unknown)}; valid: {list(AGENTS)}")
    if "frozen_pretrained" in names and "augmented" not in names:
        raise ValueError("'frozen_pretrained' uses the 'augmented' agent's encoder: run both")
    return tuple(name for name in AGENTS if name in names)


def _interval_mean(losses: list[th.Tensor]) -> float:
    return th.stack(losses).mean().item() if losses else math.nan


def _logged(step: int, total: int, every: int) -> bool:
    return step % every == 0 or step == total


def encode_dataset(agent: OfflineAgent, data: AgentData, chunk: int = 512) -> th.Tensor:
    """Unregularised features of every observation (the encoder is frozen from here on)."""
    agent.train(False)
    with th.no_grad():
        parts = [
            agent.encode(data.observations(th.arange(i, min(i + chunk, len(data)), device=data.device)))
            for i in range(0, len(data), chunk)
        ]
    return th.cat(parts)


def evaluate_actor(agent: OfflineAgent, settings: DataSettings, episodes: int, seed: int) -> list[float]:
    """Undiscounted returns of the deterministic actor on the real env (fresh episode seeds)."""
    env = settings.make_env()
    agent.train(False)
    returns = []
    for episode in range(episodes):
        obs, info = env.reset(seed=10**6 + 1000 * seed + episode)
        total, done = 0.0, False
        while not done:
            action = agent.act(obs if agent.encoder is not None else info["state"])
            obs, reward, terminated, truncated, info = env.step(action)
            total, done = total + reward, terminated or truncated
        returns.append(total)
    env.close()
    return returns


def run_agent(
    name: str,
    config: OfflineConfig,
    data: OfflineDataset,
    fixed_idx: np.ndarray,
    seed: int,
    device: th.device,
    pretrained: ALIXCnn | None = None,
) -> tuple[dict, OfflineAgent]:
    """Policy evaluation, policy improvement and the env evaluation of one agent and seed."""
    begin = time.perf_counter()
    spec = AGENTS[name]
    agent_data = AgentData(data, spec, config.gamma, device)
    obs_shape = agent_data.observations(th.zeros(1, dtype=th.long, device=device)).shape[1:]
    th.manual_seed(seed)
    agent = OfflineAgent(
        spec,
        tuple(obs_shape),
        data.actions.shape[1],
        lr=config.lr,
        tau=config.tau,
        hidden_dim=config.hidden_dim,
        actor_std=config.actor_std,
        pretrained_encoder=pretrained,
    ).to(device)
    probe = CriticProbe(agent_data, fixed_idx, seed=seed)
    rng = np.random.default_rng(seed)  # the same minibatches, in the same order, for every agent

    evaluation = [{"step": 0, "td_loss": math.nan, **probe.measure(agent)}]
    agent.train(True)
    losses: list[th.Tensor] = []
    for step in range(1, config.eval_steps + 1):
        losses.append(
            agent.evaluation_step(agent_data.batch(rng.integers(0, len(agent_data), config.batch_size)))
        )
        if _logged(step, config.eval_steps, config.log_every):
            evaluation.append({"step": step, "td_loss": _interval_mean(losses), **probe.measure(agent)})
            losses = []

    agent.freeze_critic()
    features = encode_dataset(agent, agent_data)
    agent.train(True)
    improvement = []
    for step in range(1, config.improve_steps + 1):
        idx = th.as_tensor(rng.integers(0, len(agent_data), config.batch_size), device=device)
        losses.append(agent.improvement_step(features[idx]))
        if _logged(step, config.improve_steps, config.log_every):
            improvement.append({"step": step, "policy_loss": _interval_mean(losses)})
            losses = []

    returns = evaluate_actor(agent, config.data_settings(), config.eval_episodes, seed)
    run = {
        "evaluation": evaluation,
        "improvement": improvement,
        "final_td_loss": evaluation[-1]["td_loss"],
        "final_policy_loss": improvement[-1]["policy_loss"] if improvement else math.nan,
        "returns": returns,
        "seconds": time.perf_counter() - begin,
    }
    return run, agent


def describe_data(data: OfflineDataset, path: Path, cached: bool, seconds: float) -> dict:
    episode_returns = data.episode_returns()
    ends = np.flatnonzero(data.episode_ends)
    return {
        "path": str(path),
        "cached": cached,
        "seconds": seconds,
        "transitions": len(data),
        "episodes": len(ends),
        "episode_length": int(ends[0] + 1) if len(ends) else len(data),
        "episode_return_mean": float(episode_returns.mean()) if len(ends) else math.nan,
        "episode_return_best": float(episode_returns.max()) if len(ends) else math.nan,
        "zero_reward_fraction": float(np.mean(data.rewards == 0.0)),
        "reward_mean": float(data.rewards.mean()),
        "reward_std": float(data.rewards.std()),
    }


def run_experiment(
    config: OfflineConfig,
    cache_dir: Path | str,
    log: Callable[[str], None] = print,
    command: str = "",
) -> dict:
    """Every (seed, agent) run; returns the ``results`` dict that :func:`report.write_outputs` reads."""
    begin = time.perf_counter()
    device = resolve_device(config.device)
    agents = ordered_agents(config.agents)
    data, path, cached = load_or_collect(config.data_settings(), cache_dir)
    data_info = describe_data(data, path, cached, time.perf_counter() - begin)
    log(
        f"data: {len(data)} transitions ({'cached' if cached else 'collected'}, {data_info['seconds']:.0f} s)"
    )
    fixed_idx = fixed_batch_indices(data.mc_returns(config.gamma)[1], config.fixed_batch, config.data_seed)

    runs: dict[str, dict] = {name: {"label": AGENTS[name].label, "seeds": {}} for name in agents}
    for seed in config.seeds:
        pretrained = None
        for name in agents:
            encoder_source = pretrained if name == "frozen_pretrained" else None
            run, agent = run_agent(name, config, data, fixed_idx, seed, device, encoder_source)
            if name == "augmented":
                pretrained = agent.encoder
            runs[name]["seeds"][str(seed)] = run
            last = run["evaluation"][-1]
            log(
                f"seed {seed} {name:18s} td {run['final_td_loss']:.4f}  policy {run['final_policy_loss']:.3f}  "
                f"return {np.mean(run['returns']):6.1f}  P(Q,target) {last['pearson_q_target']:.3f}  "
                f"P(Q,MC) {last['pearson_q_mc']:.3f}  [{run['seconds']:.0f} s]"
            )
    return {
        "command": command,
        "config": asdict(config),
        "data": data_info,
        "device": str(device),
        "threads": th.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "seconds": time.perf_counter() - begin,
        "agents": runs,
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_alix.analysis.offline",
        description="Offline self-overfitting experiment of A-LIX (Cetin et al. 2022, section 3.2, Table 2).",
    )
    parser.add_argument("--paper-scale", action="store_true", help="the paper's scale (use a GPU)")
    parser.add_argument("--transitions", type=int, help="random-policy transitions N")
    parser.add_argument("--eval-steps", type=int, help="policy-evaluation (SARSA) SGD steps K")
    parser.add_argument("--improve-steps", type=int, help="policy-improvement SGD steps M")
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--seeds", type=int, nargs="+", help="training seeds, e.g. --seeds 0 1 2 3")
    parser.add_argument("--agents", nargs="+", choices=list(AGENTS), help="default: all Table 2 rows")
    parser.add_argument("--image-size", type=int)
    parser.add_argument("--fast-render", action=argparse.BooleanOptionalAction, default=None)
    parser.add_argument("--eval-episodes", type=int, help="env episodes per seed for the return")
    parser.add_argument("--log-every", type=int, help="SGD steps between curve points")
    parser.add_argument("--fixed-batch", type=int, help="size of the fixed batch of the curves")
    parser.add_argument("--data-seed", type=int)
    parser.add_argument("--device", help="auto (default), cpu, cuda, cuda:1, ...")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    parser.add_argument("--out", default="logs/analysis_offline", help="output folder")
    parser.add_argument("--cache-dir", default="logs/analysis_cache", help="dataset cache folder")
    return parser.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> OfflineConfig:
    config = OfflineConfig(**PAPER_SCALE) if args.paper_scale else OfflineConfig()
    overrides = {
        f.name: getattr(args, f.name)
        for f in fields(OfflineConfig)
        if getattr(args, f.name, None) is not None
    }
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    if overrides:
        overrides["scale"] = f"{config.scale}, modified"
    return replace(config, **overrides)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.threads:
        th.set_num_threads(args.threads)
    config = config_from_args(args)
    command = "python -m sb3_alix.analysis.offline " + shlex.join(sys.argv[1:] if argv is None else argv)
    results = run_experiment(config, args.cache_dir, command=command.strip())
    table = write_outputs(results, args.out)
    print(f"wrote {table} and the plots in {table.parent} ({results['seconds'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
