"""ALIXDiagnosticsCallback inside real learn() runs: keys, no effect on training, other families."""

import csv
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN, SAC
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.logger import CSVOutputFormat, Image, KVWriter, Logger

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix.callbacks import (
    ALIXDiagnosticsCallback,
    DQNAdapter,
    SACAdapter,
    SelfOverfittingWarning,
    TD3ALIXAdapter,
    candidate_transitions,
)
from sb3_alix.extractors import ALIXCnn
from sb3_alix.td3_alix import TD3ALIX

SCALARS = [
    "nd_instant_released",
    "nd_instant_paper",
    "nd_accumulated_released",
    "nd_accumulated_paper",
    "nd_features_released",
    "pearson_q_target",
    "pearson_q_mc",
    "td_loss_zero_reward",
    "td_loss_nonzero_reward",
    "q_mean",
    "q_std",
    "jacobian_frobenius",
    "self_overfitting",
    "seconds",
]
IMAGES = ["feature_maps", "gradient_maps"]
STEPS, STARTS = 100, 60  # pixel-reach episodes are 50 steps: the logs are dumped at 50 and 100


class Capture(KVWriter):
    """Keeps every dump, images included."""

    def __init__(self) -> None:
        self.dumps: list[dict] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.dumps.append(dict(key_values))


def small_callback(**kwargs):
    return ALIXDiagnosticsCallback(**{"freq": 10, "batch_size": 16, "jacobian_batch_size": 8, **kwargs})


def td3_run(callback, folder=None):
    model = TD3ALIX(
        "CnnPolicy",
        gym.make("pixel-reach", random_goal=False),
        seed=0,
        buffer_size=1000,
        learning_starts=STARTS,
        batch_size=16,
        policy_kwargs=dict(hidden_dim=64),
    )
    capture = Capture()
    formats = [capture] + ([CSVOutputFormat(str(folder / "progress.csv"))] if folder else [])
    model.set_logger(Logger(None, formats))
    model.learn(STEPS, callback=callback, log_interval=1)
    return model, capture


@pytest.fixture(scope="module")
def td3_runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("diag")
    callback = small_callback()
    with_cb, capture = td3_run(callback, folder)
    without_cb, _ = td3_run(None)
    return with_cb, without_cb, callback, capture, folder


def test_logs_every_key_to_the_logger(td3_runs):
    _, _, callback, capture, folder = td3_runs
    assert isinstance(callback.adapter, TD3ALIXAdapter)
    assert callback.n_measurements == 5  # steps 60, 70, 80, 90, 100 (the batch needs a finished episode)
    last = capture.dumps[-1]
    for key in SCALARS:
        assert f"diagnostics/{key}" in last
    for key in IMAGES:
        image = last[f"diagnostics/{key}"]
        assert isinstance(image, Image) and image.image.ndim == 2 and image.dataformats == "HW"
    assert np.isnan(last["diagnostics/td_loss_zero_reward"])  # pixel-reach rewards are never 0
    for key in SCALARS:
        if key != "td_loss_zero_reward":
            assert np.isfinite(last[f"diagnostics/{key}"]), key
    assert -1 <= last["diagnostics/pearson_q_target"] <= 1 and last["diagnostics/jacobian_frobenius"] > 0
    with open(folder / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(f"diagnostics/{key}" in rows[-1] for key in SCALARS)
    assert not any(f"diagnostics/{key}" in rows[-1] for key in IMAGES)


def test_training_is_unchanged_and_s_never_moves(td3_runs):
    with_cb, without_cb, _, _, _ = td3_runs
    state_a, state_b = with_cb.policy.state_dict(), without_cb.policy.state_dict()
    assert state_a.keys() == state_b.keys()
    for key in state_a:  # includes S and its Adam state, which the callback's backward passes never move
        assert th.equal(state_a[key], state_b[key]), key
    assert (
        with_cb.encoder.adaptive_shift.adam_steps.item()
        == without_cb.encoder.adaptive_shift.adam_steps.item()
    )
    for opt_a, opt_b in [(with_cb.critic.optimizer, without_cb.critic.optimizer)]:
        for sa, sb in zip(opt_a.state.values(), opt_b.state.values(), strict=True):
            assert all(th.equal(sa[k], sb[k]) for k in sa)


def test_measure_restores_modes_rng_grads_and_s(td3_runs):
    model, _, callback, _, _ = td3_runs
    model.policy.set_training_mode(True)
    model.actor.eval()  # an unusual mix of modes must come back as it was
    modes = [m.training for m in model.policy.modules()]
    grads = [None if p.grad is None else p.grad.clone() for p in model.policy.parameters()]
    s = model.encoder.adaptive_shift.S.clone()
    torch_state, numpy_state = th.get_rng_state(), np.random.get_state()
    batch_obs = callback.batch.observations.clone()
    assert callback.measure() is not None
    assert [m.training for m in model.policy.modules()] == modes
    for before, p in zip(grads, model.policy.parameters(), strict=True):
        assert (before is None and p.grad is None) or th.equal(before, p.grad)
    assert th.equal(s, model.encoder.adaptive_shift.S)
    assert th.equal(torch_state, th.get_rng_state())
    after = np.random.get_state()
    assert numpy_state[0] == after[0] and np.array_equal(numpy_state[1], after[1])
    assert th.equal(batch_obs, callback.batch.observations)  # the batch is fixed
    assert model.encoder.nd_probe.pop_mean_nd() is None  # alix/nd logging saw no extra backward


def test_self_overfitting_warning_fires_once(td3_runs, monkeypatch):
    model, _, _, _, _ = td3_runs
    callback = small_callback(patience=2)
    callback.init_callback(model)
    compute = callback._compute

    def overfit():
        scalars, images = compute()
        return {**scalars, "pearson_q_target": 0.99, "pearson_q_mc": 0.1}, images

    monkeypatch.setattr(callback, "_compute", overfit)
    assert callback.measure()["self_overfitting"] == 0.0
    with pytest.warns(SelfOverfittingWarning, match="self-overfitting"):
        assert callback.measure()["self_overfitting"] == 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert callback.measure()["self_overfitting"] == 1.0  # flagged again, printed only once


def stock_run(cls, env_id, **kwargs):
    policy_kwargs = dict(features_extractor_class=ALIXCnn, net_arch=[32])
    model = cls(
        "CnnPolicy",
        gym.make(env_id),
        seed=0,
        buffer_size=1000,
        learning_starts=STARTS,
        batch_size=16,
        policy_kwargs=policy_kwargs,
        **kwargs,
    )
    capture = Capture()
    model.set_logger(Logger(None, [capture]))
    callback = small_callback(freq=20)
    model.learn(STEPS, callback=callback, log_interval=1)
    return model, callback, capture


@pytest.mark.parametrize(
    "cls, env_id, kwargs, adapter, buffer_class",
    [
        (SAC, "pixel-reach", dict(n_steps=3, train_freq=4), SACAdapter, NStepReplayBuffer),
        (DQN, "pixel-reach-discrete", dict(train_freq=2), DQNAdapter, ReplayBuffer),
    ],
)
def test_stock_sb3_algorithms_with_alixcnn(cls, env_id, kwargs, adapter, buffer_class):
    model, callback, capture = stock_run(cls, env_id, **kwargs)
    assert type(callback.adapter) is adapter and type(model.replay_buffer) is buffer_class
    assert callback.n_measurements == 3
    last = capture.dumps[-1]
    assert all(f"diagnostics/{key}" in last for key in SCALARS + IMAGES)
    assert np.isfinite(last["diagnostics/pearson_q_mc"]) and last["diagnostics/jacobian_frobenius"] > 0
    # MC returns from the raw per-step rewards: the first episode's first transition
    slots, envs, returns = candidate_transitions(model.replay_buffer, model.gamma)
    assert slots.size == 100 and (envs == 0).all()  # both episodes have finished by now
    first = model.replay_buffer.rewards[:50, 0].astype(np.float64)
    assert returns[slots == 0][0] == pytest.approx(float(first @ model.gamma ** np.arange(50)))


def test_unknown_model_is_rejected():
    class Fake:
        pass

    with pytest.raises(ValueError, match="no diagnostics adapter"):
        small_callback().init_callback(Fake())
