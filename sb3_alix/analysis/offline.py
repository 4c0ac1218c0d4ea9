"""The paper's offline "self-overfitting" experiment (section 3.2, Table 2, Figures 2, 3 and 7).

1. Collect ``transitions`` steps of a uniform random policy on ``dmc-cheetah-run`` (pixels and
   proprioceptive states; cached, :mod:`sb3_alix.analysis.dataset`).
2. Policy evaluation: ``eval_steps`` SGD steps of SARSA for the data's policy
   (:mod:`sb3_alix.analysis.agents`), logging the fixed-batch curves every ``log_every`` steps
   (:mod:`sb3_alix.analysis.measurements`).
3. Policy improvement: ``improve_steps`` SGD steps of an actor against the frozen critic.
4. The actor's return on the real env, ``eval_episodes`` episodes per seed.

The curves are measured on a fixed batch of the training data (as the paper) and, with
``heldout_transitions``, on a fixed batch of held-out episodes of the same policy (other seeds).

For each seed every agent starts from the same networks and sees the same minibatches in the same
order (appendix B.1). Outputs: :mod:`sb3_alix.analysis.report`. Command::

    python -m sb3_alix.analysis.offline                      # reduced scale (CPU, < 30 min)
    python -m sb3_alix.analysis.offline --paper-scale --device cuda
"""

from __future__ import annotations

import math
import multiprocessing
import os
import shlex
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch as th

from sb3_alix.analysis.agents import AGENTS, MIN_IMAGE_SIZE, AgentData, OfflineAgent
from sb3_alix.analysis.dataset import (
    EPISODE_SEED_STRIDE,
    SEED_MAX,
    DataSettings,
    OfflineDataset,
    load_or_collect,
)
from sb3_alix.analysis.measurements import CriticProbe, fixed_batch_indices
from sb3_alix.analysis.report import write_outputs
from sb3_alix.checks import is_bool, is_int, is_number, require
from sb3_alix.commands import (
    OneLineParser,
    add_options,
    flags_of,
    option,
    parse_options,
    parser_for,
    run_command,
)
from sb3_alix.extractors import ALIXCnn

PROG = "python -m sb3_alix.analysis.offline"
EVAL_SEED_OFFSET, EVAL_SEED_STRIDE = 10**6, 1000


def evaluation_seed(seed: int, episode: int) -> int:
    """The env seed of the actor's ``episode``-th return episode for training ``seed``."""
    return EVAL_SEED_OFFSET + EVAL_SEED_STRIDE * seed + episode


def _python(value: object) -> object:
    """``value`` with numpy numbers (alone or in a tuple) as Python's."""
    if isinstance(value, tuple):
        return tuple(_python(v) for v in value)
    return value.item() if isinstance(value, np.generic) else value


def _finite(value: object) -> bool:
    return is_number(value) and math.isfinite(value)


def _device_here(device: str) -> bool:
    """``device`` is this machine's CPU or one of its CUDA devices."""
    try:
        parsed = th.device(device)
    except RuntimeError:
        return False
    if parsed.type == "cuda":
        return (parsed.index or 0) < th.cuda.device_count()  # 0 without CUDA
    return parsed.type == "cpu"


def _devices_here() -> str:
    count = th.cuda.device_count()
    if not count:
        return f"cpu (torch {th.__version__} finds no CUDA device here)"
    return "cpu, cuda" + "".join(f", cuda:{i}" for i in range(count))


def _name(field: str) -> str:
    """``field`` as its errors name it: with its command-line option where it has one."""
    flags = OPTION_FLAGS.get(field)
    return field if flags is None else f"{field} ({flags})"


@dataclass(frozen=True)
class OfflineConfig:
    """The experiment's settings; the defaults are the reduced (2-core CPU) scale.

    Every field but ``scale`` is an option of the command (:func:`parse_command`). The constructor checks
    every field (type, range, the device, the env's limits, cross-checks such as the fixed batch needing
    that many transitions of completed episodes): a :class:`~sb3_alix.checks.BadArgument` naming the
    field (and its command-line option), its value and what is allowed.
    """

    scale: str = "reduced"
    transitions: int = option(5_000, help="random-policy transitions N of the training data")
    eval_steps: int = option(1_000, help="policy-evaluation (SARSA) SGD steps K")
    improve_steps: int = option(1_000, help="policy-improvement SGD steps M")
    batch_size: int = option(32, help="SGD minibatch size")
    seeds: tuple[int, ...] = option((0, 1), help="training seeds, e.g. --seeds 0 1 2 3")
    image_size: int = option(48, help="side of the rendered frames, px")
    fast_render: bool = option(True, help="render without shadows and reflections")
    eval_episodes: int = option(2, help="env episodes per seed for the actor's return")
    log_every: int = option(100, help="SGD steps between curve points")
    fixed_batch: int = option(256, help="size of the fixed batches of the curves")
    heldout_transitions: int = option(
        10_000, help="transitions of held-out episodes (the next data seed) for the curves (0: none)"
    )
    agents: tuple[str, ...] = option(
        tuple(AGENTS), help="Table 2 rows (docs/analysis.md)", choices=tuple(AGENTS), metavar="AGENT"
    )
    episode_seconds: float | None = option(
        None, help="episode time limit in seconds; None: dm_control's 10 s"
    )
    data_seed: int = option(0, help="seed of the data collection (held-out data: data_seed + 1)")
    gamma: float = option(0.99, help="discount")
    lr: float = option(1e-4, help="Adam learning rate of every network")
    tau: float = option(0.01, help="EMA rate of the target trunk and heads")
    actor_std: float = option(0.1, help="std of the actor's exploration noise inside its loss")
    hidden_dim: int = option(1024, help="width of the trunks' and heads' hidden layers")
    device: str = option("auto", help="auto (CUDA when there is one), cpu, cuda, cuda:1, ...")

    def __post_init__(self) -> None:
        for f in fields(self):  # env seeds and results.json need Python's numbers
            object.__setattr__(self, f.name, _python(getattr(self, f.name)))
        steps = ("transitions", "eval_steps", "improve_steps", "batch_size", "eval_episodes", "log_every")
        for name in (*steps, "image_size", "hidden_dim"):
            self._require_int(name, 1)
        self._require_int("fixed_batch", 2)  # a Pearson correlation needs two values
        self._require_int("heldout_transitions", 0)
        self._require_int("data_seed", 0)
        seconds = self.episode_seconds
        self._require(
            seconds is None or (_finite(seconds) and seconds > 0), "episode_seconds", "a number > 0 or None"
        )
        self._require(_finite(self.gamma) and 0 <= self.gamma <= 1, "gamma", "a number in [0, 1]")
        self._require(_finite(self.lr) and self.lr > 0, "lr", "a number > 0")
        self._require(_finite(self.tau) and 0 < self.tau <= 1, "tau", "a number in (0, 1]")
        self._require(_finite(self.actor_std) and self.actor_std >= 0, "actor_std", "a number >= 0")
        self._require(isinstance(self.scale, str), "scale", "a string")
        self._require(is_bool(self.fast_render), "fast_render", "a bool")
        seeds, agents = self.seeds, self.agents
        ints = isinstance(seeds, tuple) and seeds and all(is_int(s) and s >= 0 for s in seeds)
        self._require(
            ints and len(set(seeds)) == len(seeds), "seeds", "a non-empty tuple of distinct ints >= 0"
        )
        known = (
            isinstance(agents, tuple) and agents and all(isinstance(a, str) and a in AGENTS for a in agents)
        )
        self._require(known, "agents", f"a non-empty tuple of {', '.join(AGENTS)}")
        self._require(
            "frozen_pretrained" not in agents or "augmented" in agents,
            "agents",
            "a tuple with 'augmented' where it has 'frozen_pretrained' (which uses its encoder)",
        )
        self._require(
            isinstance(self.device, str) and (self.device == "auto" or _device_here(self.device)),
            "device",
            f"'auto' or a torch device here: {_devices_here()}",
        )
        self._check_against_the_env()

    def _require(self, ok: bool, field: str, allowed: str) -> None:
        require(ok, _name(field), getattr(self, field), allowed)

    def _require_int(self, field: str, least: int) -> None:
        value = getattr(self, field)
        self._require(is_int(value) and value >= least, field, f"an int >= {least}")

    def _check_against_the_env(self) -> None:
        """The image size, the fixed batches and the seeds against the env (built once per time limit)."""
        data = self.data_settings()
        pixels = any(AGENTS[name].inputs == "pixels" for name in self.agents)
        least, most = MIN_IMAGE_SIZE if pixels else 1, data.max_image_size()
        needs = f"the encoder needs {MIN_IMAGE_SIZE} px; " if pixels else ""
        self._require(
            least <= self.image_size <= most,
            "image_size",
            f"an int in [{least}, {most}] ({needs}{data.env_id} renders up to {most} px)",
        )
        steps = data.episode_steps()
        needed = math.ceil(self.fixed_batch / steps) * steps
        datasets = [("transitions", data, "")]
        if self.heldout_transitions:
            datasets.append(("heldout_transitions", self.heldout_settings(), ", or 0 (no held-out curves)"))
        for name, settings, other in datasets:
            have = settings.completed_transitions()
            smaller = f", or fixed_batch <= {have}" if have >= 2 else ""
            self._require(
                have >= self.fixed_batch,
                name,
                f"an int >= {needed} for fixed_batch = {self.fixed_batch} (the fixed batch takes transitions of "
                f"completed {steps}-step episodes: {settings.transitions} have {have}){smaller}{other}",
            )
        # the held-out data is collected with data_seed + 1
        max_data_seed = min(kept.max_seed() - k for k, (_, kept, _) in enumerate(datasets))
        self._require(
            self.data_seed <= max_data_seed,
            "data_seed",
            f"an int in [0, {max_data_seed}] (the env seeds of its episodes, data_seed * {EPISODE_SEED_STRIDE} "
            f"+ episode, and of the held-out data's, with data_seed + 1, must be <= {SEED_MAX})",
        )
        max_seed = (SEED_MAX - evaluation_seed(0, self.eval_episodes - 1)) // EVAL_SEED_STRIDE
        self._require(
            max(self.seeds) <= max_seed,
            "seeds",
            f"ints in [0, {max_seed}] (the env seeds of the {self.eval_episodes} return episodes, "
            f"{EVAL_SEED_OFFSET} + {EVAL_SEED_STRIDE} seed + episode, must be <= {SEED_MAX})",
        )

    def data_settings(self) -> DataSettings:
        return DataSettings(
            transitions=self.transitions,
            image_size=self.image_size,
            fast_render=self.fast_render,
            episode_seconds=self.episode_seconds,
            seed=self.data_seed,
        )

    def heldout_settings(self) -> DataSettings:
        """Episodes of the same policy that policy evaluation never sees (the next data seed)."""
        return replace(self.data_settings(), transitions=self.heldout_transitions, seed=self.data_seed + 1)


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
    """``names`` in Table 2's order (the augmented agent before the pre-trained frozen CNN that copies it)."""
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
        obs, info = env.reset(seed=evaluation_seed(seed, episode))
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
    heldout: tuple[OfflineDataset, np.ndarray] | None = None,
) -> tuple[dict, OfflineAgent]:
    """Policy evaluation, policy improvement and the env evaluation of one agent and seed.

    :param heldout: held-out data and its fixed batch: their Q statistics are logged as ``heldout_*``.
    """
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
    heldout_probe = None
    if heldout is not None:
        heldout_data = AgentData(heldout[0], spec, config.gamma, device)
        heldout_probe = CriticProbe(heldout_data, heldout[1], seed=seed, encoder_stats=False)
    rng = np.random.default_rng(seed)  # the same minibatches, in the same order, for every agent

    def measure(step: int, td_loss: float) -> dict:
        row = {"step": step, "td_loss": td_loss, **probe.measure(agent)}
        if heldout_probe is not None:
            row.update({f"heldout_{k}": v for k, v in heldout_probe.measure(agent).items()})
        return row

    evaluation = [measure(0, math.nan)]
    agent.train(True)
    losses: list[th.Tensor] = []
    for step in range(1, config.eval_steps + 1):
        losses.append(
            agent.evaluation_step(agent_data.batch(rng.integers(0, len(agent_data), config.batch_size)))
        )
        if _logged(step, config.eval_steps, config.log_every):
            evaluation.append(measure(step, _interval_mean(losses)))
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
        "final_policy_loss": improvement[-1]["policy_loss"],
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


@dataclass
class ExperimentData:
    """The training data, its fixed batch, and the held-out data with its fixed batch (or ``None``)."""

    data: OfflineDataset
    fixed_idx: np.ndarray
    info: dict
    heldout: tuple[OfflineDataset, np.ndarray] | None
    heldout_info: dict | None


def load_data(config: OfflineConfig, cache_dir: Path | str) -> ExperimentData:
    """The cached datasets of ``config`` (collected first where missing) and their fixed batches."""
    begin = time.perf_counter()
    data, path, cached = load_or_collect(config.data_settings(), cache_dir)
    info = describe_data(data, path, cached, time.perf_counter() - begin)
    fixed_idx = fixed_batch_indices(data.mc_returns(config.gamma)[1], config.fixed_batch, config.data_seed)
    heldout, heldout_info = None, None
    if config.heldout_transitions > 0:
        begin = time.perf_counter()
        heldout_data, heldout_path, heldout_cached = load_or_collect(config.heldout_settings(), cache_dir)
        heldout_info = describe_data(heldout_data, heldout_path, heldout_cached, time.perf_counter() - begin)
        heldout_idx = fixed_batch_indices(
            heldout_data.mc_returns(config.gamma)[1], config.fixed_batch, config.data_seed
        )
        heldout = (heldout_data, heldout_idx)
    return ExperimentData(data, fixed_idx, info, heldout, heldout_info)


def run_seed(
    config: OfflineConfig,
    cache_dir: Path | str,
    seed: int,
    threads: int | None = None,
    log: Callable[[str], None] = print,
    loaded: ExperimentData | None = None,
) -> dict[str, dict]:
    """Every agent of ``config`` for one seed (in Table 2's order): ``{agent: run}``.

    :param threads: torch CPU threads of this process (a worker of :func:`run_experiment`).
    :param loaded: the data, when the caller has it (else read from ``cache_dir``).
    """
    if threads:
        th.set_num_threads(threads)
    device = resolve_device(config.device)
    loaded = loaded or load_data(config, cache_dir)
    runs, pretrained = {}, None
    for name in ordered_agents(config.agents):
        encoder_source = pretrained if name == "frozen_pretrained" else None
        run, agent = run_agent(
            name, config, loaded.data, loaded.fixed_idx, seed, device, encoder_source, loaded.heldout
        )
        if name == "augmented":
            pretrained = agent.encoder
        runs[name] = run
        last = run["evaluation"][-1]
        log(
            f"seed {seed} {name:18s} td {run['final_td_loss']:.4f}  policy {run['final_policy_loss']:.3f}  "
            f"return {np.mean(run['returns']):6.1f}  P(Q,target) {last['pearson_q_target']:.3f}  "
            f"P(Q,MC) {last['pearson_q_mc']:.3f}  held-out P(Q,MC) "
            f"{last.get('heldout_pearson_q_mc', math.nan):.3f}  [{run['seconds']:.0f} s]"
        )
    return runs


def run_experiment(
    config: OfflineConfig,
    cache_dir: Path | str,
    log: Callable[[str], None] = print,
    command: str = "",
    workers: int = 1,
    worker_threads: int | None = None,
) -> dict:
    """Every (seed, agent) run; returns the ``results`` dict that :func:`report.write_outputs` reads.

    :param workers: processes running seeds in parallel; they print their progress lines themselves.
    :param worker_threads: torch threads of each worker (default ``cpu_count // workers``).
    """
    begin = time.perf_counter()
    device = resolve_device(config.device)
    agents = ordered_agents(config.agents)
    loaded = load_data(config, cache_dir)  # collects once, before any worker starts
    log(
        f"data: {len(loaded.data)} transitions ({'cached' if loaded.info['cached'] else 'collected'}, "
        f"{loaded.info['seconds']:.0f} s)"
    )
    if loaded.heldout_info is not None:
        log(
            f"held-out data: {loaded.heldout_info['transitions']} transitions "
            f"({'cached' if loaded.heldout_info['cached'] else 'collected'})"
        )

    workers = max(1, min(workers, len(config.seeds)))
    if workers == 1:
        per_seed = [run_seed(config, cache_dir, seed, log=log, loaded=loaded) for seed in config.seeds]
        threads = th.get_num_threads()
    else:
        threads = worker_threads or max(1, (os.cpu_count() or 1) // workers)
        context = multiprocessing.get_context("spawn")  # no forked torch / MuJoCo state
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = [pool.submit(run_seed, config, cache_dir, seed, threads) for seed in config.seeds]
            per_seed = [future.result() for future in futures]
    runs: dict[str, dict] = {name: {"label": AGENTS[name].label, "seeds": {}} for name in agents}
    for seed, seed_runs in zip(config.seeds, per_seed, strict=True):
        for name in agents:
            runs[name]["seeds"][str(seed)] = seed_runs[name]
    return {
        "command": command,
        "config": asdict(config),
        "data": loaded.info,
        "heldout_data": loaded.heldout_info,
        "device": str(device),
        "threads": threads,
        "workers": workers,
        "cpu_count": os.cpu_count(),
        "seconds": time.perf_counter() - begin,
        "agents": runs,
    }


OPTION_FLAGS = {f.name: flags_of(f)[-1] for f in fields(OfflineConfig) if "option" in f.metadata}


@dataclass(frozen=True)
class OfflineCommand:
    """The command's options that are not :class:`OfflineConfig` fields."""

    paper_scale: bool = option(
        False, help="the paper's scale (use a GPU) as the defaults of the experiment settings below"
    )
    threads: int | None = option(None, help="torch CPU threads; None: torch's own", at_least=1)
    workers: int = option(1, help="processes running seeds in parallel", at_least=1)
    out: Path = option(Path("logs/analysis_offline"), help="output folder")
    cache_dir: Path = option(Path("logs/analysis_cache"), help="dataset cache folder")


def _parser() -> OneLineParser:
    parser = parser_for(
        OfflineCommand,
        PROG,
        "Offline self-overfitting experiment of A-LIX (Cetin et al. 2022, section 3.2, Table 2).",
    )
    return add_options(
        parser, OfflineConfig, "experiment settings (OfflineConfig; defaults: the reduced scale)"
    )


def parse_command(argv: list[str]) -> tuple[OfflineCommand, OfflineConfig]:
    """The command line: the command's options and the config, the scale's with the options given on top
    (``scale`` then ends in ``, modified``); a bad one raises a one-line ValueError."""
    parser = _parser()
    command = parse_options(OfflineCommand, argv, parser)
    scale = OfflineConfig(**PAPER_SCALE) if command.paper_scale else OfflineConfig()
    parser.set_defaults(**asdict(scale))
    config = parse_options(OfflineConfig, argv, parser)
    return command, config if config == scale else replace(config, scale=f"{scale.scale}, modified")


def run_command_line(argv: list[str]) -> None:
    """Run the experiment of the command line ``argv``; every input is checked before anything is collected."""
    command, config = parse_command(argv)
    if command.threads is not None:
        th.set_num_threads(command.threads)
    results = run_experiment(
        config,
        command.cache_dir,
        command=f"{PROG} {shlex.join(argv)}".strip(),
        workers=command.workers,
        worker_threads=command.threads,
    )
    table = write_outputs(results, command.out)
    print(f"wrote {table} and the plots in {table.parent} ({results['seconds'] / 60:.1f} min)")


def main(argv: list[str] | None = None) -> int:
    """The command; returns the exit status (2, with one line: a bad option or config field)."""
    return run_command(PROG, run_command_line, argv)


if __name__ == "__main__":
    sys.exit(main())
