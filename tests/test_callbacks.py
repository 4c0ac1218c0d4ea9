"""ALIXDiagnosticsCallback inside real learn() runs: keys, no effect on training, other families,
and the scalars of DQNALIX / DER against a hand computation."""

import csv
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import dqn_env
from sb3_contrib import QRDQN, TQC
from stable_baselines3 import DQN, SAC, TD3
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.logger import CSVOutputFormat, Image, KVWriter, Logger

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix.callbacks import (
    ALIXDiagnosticsCallback,
    ContinuousCriticAdapter,
    DiscreteQAdapter,
    SelfOverfittingWarning,
    candidate_transitions,
)
from sb3_alix.diagnostics import CriticMeasurement
from sb3_alix.dqn_alix import DER, DQNALIX, NoisyLinear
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


def keep_measurements(callback):
    """Collect what each measurement returns in ``callback.measured``."""
    callback.measured = []
    measure = callback.measure

    def wrapped():
        scalars = measure()
        if scalars is not None:
            callback.measured.append(scalars)
        return scalars

    callback.measure = wrapped
    return callback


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
    callback = keep_measurements(small_callback())
    with_cb, capture = td3_run(callback, folder)
    without_cb, capture_without = td3_run(None)
    return with_cb, without_cb, callback, capture, folder, capture_without


def test_logs_every_key_to_the_logger(td3_runs):
    model, _, callback, capture, folder, _ = td3_runs
    assert callback.critic is model  # our agent is its own critic: no adapter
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


def test_every_measurement_reaches_the_logger(td3_runs):
    """Five measurements (steps 60-100) fall between the dumps at 50 and 100: the dump holds their mean."""
    _, _, callback, capture, _, _ = td3_runs
    assert len(callback.measured) == 5
    for key in ("q_mean", "pearson_q_target", "nd_instant_released"):
        values = [m[key] for m in callback.measured]
        assert len(set(values)) == 5, key  # distinct: the last one alone would not pass
        assert capture.dumps[-1][f"diagnostics/{key}"] == pytest.approx(np.mean(values), rel=1e-9), key


def test_our_agents_alix_logs_are_their_own(td3_runs):
    """TD3ALIX.train() logs alix/S and alix/nd; the callback adds none (no second pop of the probe)."""
    _, _, callback, capture, _, capture_without = td3_runs
    assert callback.encoders == {}
    dumps = [{k: v for k, v in d.items() if k.startswith("alix/")} for d in capture.dumps]
    assert dumps == [{k: v for k, v in d.items() if k.startswith("alix/")} for d in capture_without.dumps]
    assert set(dumps[-1]) == {"alix/S", "alix/nd"}


def test_training_is_unchanged_and_s_never_moves(td3_runs):
    with_cb, without_cb, _, _, _, _ = td3_runs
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
    model, _, callback, _, _, _ = td3_runs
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
    model, _, _, _, _, _ = td3_runs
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
        (SAC, "pixel-reach", dict(n_steps=3, train_freq=4), ContinuousCriticAdapter, NStepReplayBuffer),
        (TD3, "pixel-reach", dict(train_freq=4), ContinuousCriticAdapter, ReplayBuffer),
        (TQC, "pixel-reach", dict(train_freq=4), ContinuousCriticAdapter, ReplayBuffer),
        (DQN, "pixel-reach-discrete", dict(train_freq=2), DiscreteQAdapter, ReplayBuffer),
        (QRDQN, "pixel-reach-discrete", dict(train_freq=2), DiscreteQAdapter, ReplayBuffer),
    ],
)
def test_stock_sb3_algorithms_with_alixcnn(cls, env_id, kwargs, adapter, buffer_class):
    model, callback, capture = stock_run(cls, env_id, **kwargs)
    assert type(callback.critic) is adapter and type(model.replay_buffer) is buffer_class
    assert callback.n_measurements == 3
    last = capture.dumps[-1]
    assert all(f"diagnostics/{key}" in last for key in SCALARS + IMAGES)
    alix = {key for key in last if key.startswith("alix/")}  # as ALIXLoggingCallback: actor, critic
    assert alix == (
        {"alix/S", "alix/nd"} | ({"alix/actor/S", "alix/actor/nd"} if cls in (SAC, TD3, TQC) else set())
    )
    assert all(np.isfinite(last[key]) for key in alix) and last["alix/S"] != 1.25
    assert np.isfinite(last["diagnostics/pearson_q_mc"]) and last["diagnostics/jacobian_frobenius"] > 0
    # MC returns from the raw per-step rewards: the first episode's first transition
    slots, envs, returns = candidate_transitions(model.replay_buffer, model.gamma)
    assert slots.size == 100 and (envs == 0).all()  # both episodes have finished by now
    first = model.replay_buffer.rewards[:50, 0].astype(np.float64)
    assert returns[slots == 0][0] == pytest.approx(float(first @ model.gamma ** np.arange(50)))


class BackwardInTarget(DiscreteQAdapter):
    """DQN's critic whose target also back-propagates through the drop-in encoder in training mode, as
    a family whose loss reaches the encoder's probe would."""

    def td_target(self, batch):
        self.encoder.train(True)
        with th.enable_grad():
            self.encoder(batch.observations).square().sum().backward()
        self.encoder.train(False)
        return super().td_target(batch)


def test_a_measurement_pauses_the_dual_step_of_its_critics_encoder(one_torch_thread):
    """A drop-in ALIXCnn steps S inside every backward pass; inside a measurement its critic's encoder
    measures ND but S stays, while the same backward outside one moves S."""
    model = DQN("CnnPolicy", gym.make("pixel-reach-discrete"), seed=0, buffer_size=200, learning_starts=100,
                policy_kwargs=dict(features_extractor_class=ALIXCnn, net_arch=[32]))  # fmt: skip
    model.learn(60)  # an episode and more in the buffer, no update
    critic, batch = BackwardInTarget(model), model.replay_buffer.sample(8)
    probe, shift = critic.encoder.nd_probe, critic.encoder.adaptive_shift
    before, passes = shift.S.clone(), probe.backward_passes
    CriticMeasurement(batch, np.arange(8.0), jacobian_batch_size=4).measure(critic)
    assert probe.backward_passes == passes + 1 and probe.pop_mean_nd() is not None  # ND measured
    assert th.equal(shift.S, before) and not probe.steps_paused  # S held, the pause lifted
    critic.td_target(batch)
    assert not th.equal(shift.S, before)


def test_unknown_model_is_rejected():
    class Fake:
        pass

    with pytest.raises(ValueError, match="no diagnostics critic for Fake"):
        small_callback().init_callback(Fake())


# --------------------------------------------------------------------------------------------
# DQNALIX / DER (C51 + noisy + dueling) against a hand computation
# --------------------------------------------------------------------------------------------
def _softmax(x):
    e = np.exp(x - x.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def _mlp(seq, x):
    """The head's two noisy layers in eval mode, i.e. with their mean weights, in numpy."""
    first, _, second = seq
    assert isinstance(first, NoisyLinear) and isinstance(second, NoisyLinear)
    w1, b1, w2, b2 = (
        t.detach().double().numpy()
        for t in (first.weight_mu, first.bias_mu, second.weight_mu, second.bias_mu)
    )
    return np.maximum(x @ w1.T + b1, 0.0) @ w2.T + b2


def _logits(q_net, obs):
    """Atom logits (B, A, N): pixels scaled in numpy, the eval-mode convs and trunk, then the dueling
    combination V + A - mean_a A in numpy."""
    x = th.as_tensor(obs.numpy().astype(np.float32) / np.float32(255) - np.float32(0.5))
    with th.no_grad():
        features = q_net.encoder.trunk(q_net.encoder.convs(x).flatten(1)).double().numpy()
    head = q_net.head
    advantages = _mlp(head.net, features).reshape(len(x), head.n_actions, head.n_atoms)
    value = _mlp(head.value, features).reshape(len(x), 1, head.n_atoms)
    return value + advantages - advantages.mean(1, keepdims=True)


def _projected(probs, rewards, dones, discounts, z):
    """C51's projection, the classic floor/ceil form (Bellemare et al. 2017, algorithm 1)."""
    dz = z[1] - z[0]
    out = np.zeros_like(probs)
    for i in range(len(probs)):
        tz = np.clip(rewards[i] + (1 - dones[i]) * discounts[i] * z, z[0], z[-1])
        b = np.clip((tz - z[0]) / dz, 0, len(z) - 1)
        low, up = np.floor(b).astype(int), np.ceil(b).astype(int)
        for j in range(len(z)):
            if low[j] == up[j]:
                out[i, low[j]] += probs[i, j]
            else:
                out[i, low[j]] += probs[i, j] * (up[j] - b[j])
                out[i, up[j]] += probs[i, j] * (b[j] - low[j])
    return out


@pytest.mark.parametrize("cls", [DQNALIX, DER])
def test_dqn_alix_and_der_scalars_by_hand(cls, one_torch_thread):
    th.manual_seed(0)
    env = dqn_env()
    # the target net lags (60 updates, copied every 7th), so a target from the online net shows
    model = cls(
        "CnnPolicy",
        env,
        seed=0,
        buffer_size=1000,
        learning_starts=50,
        batch_size=8,
        target_update_interval=7,
        policy_kwargs=dict(hidden_dim=32),
    )
    model.set_logger(Logger(None, [Capture()]))
    callback = small_callback(freq=80, jacobian_batch_size=4)
    model.learn(80, callback=callback)
    assert callback.critic is model and model._n_updates % 7 != 0
    scalars = callback.measure()

    model.policy.set_training_mode(False)  # the deterministic network: no A-LIX mixing
    batch, z = callback.batch, model.policy.support.double().numpy()
    rows, actions = np.arange(16), batch.actions.long().view(-1).numpy()
    q = (_softmax(_logits(model.q_net, batch.observations)) * z).sum(-1)[rows, actions]
    next_online = (_softmax(_logits(model.q_net, batch.next_observations)) * z).sum(-1)
    next_probs = _softmax(_logits(model.q_net_target, batch.next_observations))[rows, next_online.argmax(1)]
    rewards, dones, discounts = (
        t.double().view(-1).numpy() for t in (batch.rewards, batch.dones, batch.discounts)
    )
    target = (_projected(next_probs, rewards, dones, discounts, z) * z).sum(-1)

    mc = callback.measurement.mc_returns
    assert scalars["pearson_q_target"] == pytest.approx(np.corrcoef(q, target)[0, 1], abs=1e-5)
    assert scalars["pearson_q_mc"] == pytest.approx(np.corrcoef(q, mc)[0, 1], abs=1e-5)
    assert scalars["q_mean"] == pytest.approx(q.mean(), abs=1e-5)
    nonzero = rewards != 0
    assert nonzero.all() and np.isnan(scalars["td_loss_zero_reward"])  # pixel-reach rewards are never 0
    assert scalars["td_loss_nonzero_reward"] == pytest.approx(np.mean((q - target) ** 2), rel=1e-4)
    assert np.isfinite(scalars["nd_instant_released"]) and scalars["jacobian_frobenius"] > 0
