"""The ``compile`` switch (:mod:`sb3_alix.compiling`): a compiled update equals the eager one, a compiled
run's ``S`` follows the eager trajectory, a compiled model saves, loads and trains on, and the switch
is refused in one line where inductor cannot run. (The fixture learning tests run compiled too:
``test_td3_alix.py`` and ``test_dqn_alix.py``, the ``compiled`` ids.)"""

import contextlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import torch._inductor.config as inductor_config
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import set_random_seed

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix import DQNALIX, TD3ALIX, TD3NoAug
from sb3_alix.compiling import check_compile, inductor_options
from sb3_alix.extractors import ALIXCnn
from sb3_alix.layers import device_form

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = dict(buffer_size=1000, learning_starts=40, batch_size=16, seed=0, policy_kwargs=dict(hidden_dim=32))
AGENTS = {"td3_alix": (TD3ALIX, "pixel-reach"), "dqn_alix": (DQNALIX, "pixel-reach-discrete")}


def agent(name: str, compile: bool, **kwargs):
    cls, env_id = AGENTS[name]
    return cls("CnnPolicy", gym.make(env_id), compile=compile, **{**TINY, **kwargs})


def trained_state(model) -> dict[str, th.Tensor]:
    return {key: value.detach().float().clone() for key, value in model.policy.state_dict().items()}


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_compiled_update_equals_eager(name):
    """The same seeded steps and one update (acting through the compiled networks before it): every
    parameter, buffer and S as eager, to float32 tolerance."""
    states, shifts = [], []
    for compile in (False, True):
        model = agent(name, compile, train_freq=1, gradient_steps=1)
        initial = float(model.encoder.adaptive_shift.S)
        model.learn(TINY["learning_starts"] + 1)
        assert model._n_updates == 1
        states.append(trained_state(model))
        shifts.append(float(model.encoder.adaptive_shift.S))
    eager, compiled = states
    assert eager.keys() == compiled.keys()  # compiling renames nothing: saved models are interchangeable
    # atol: a tenth of an Adam step (lr 1e-4), which an element with a gradient near Adam's eps can move
    # by a few 1e-6 in one step from a float32 rounding of its gradient
    for key in eager:
        th.testing.assert_close(
            compiled[key], eager[key], rtol=1e-5, atol=1e-5, msg=lambda m, key=key: f"{key}: {m}"
        )
    assert shifts[1] != initial and shifts[1] == pytest.approx(shifts[0], rel=1e-6)  # S moved, as eager


@pytest.mark.parametrize(
    "regularizer, form",
    [("alix", contextlib.nullcontext), ("none", contextlib.nullcontext), ("alix", device_form)],
    ids=["alix", "none", "alix-cuda-form"],
)
def test_compiled_conv_stack_equals_eager(regularizer, form):
    """The encoder's conv stack compiled in one graph (``fullgraph``: a graph break fails), the ND probe
    eager after it: the same maps, conv gradients, measured ND and dual step as the eager encoder. An
    agent on a CPU compiles a mixing stack only on CUDA (``ALIXPolicy.compile_networks``), where the
    mixing is the matrix form: ``device_form`` compiles that form here, against the eager CPU form."""
    space = gym.spaces.Box(0, 255, (9, 32, 32), np.uint8)
    obs = th.randint(0, 256, (8, 9, 32, 32), dtype=th.uint8)
    results = []
    for compile in (False, True):
        th.manual_seed(0)
        encoder = ALIXCnn(space, regularizer=regularizer, dual_step_in_backward=False)
        if compile:
            encoder.compile_stack(fullgraph=True, dynamic=False, options=inductor_options(th.device("cpu")))
        with form() if compile else contextlib.nullcontext():
            maps = encoder.feature_maps(obs)
        maps.square().sum().backward()
        encoder.dual_step()
        grads = [p.grad.clone() for p in encoder.convs.parameters()]
        results.append((maps.detach(), grads, encoder.nd_probe.pop_mean_nd(), encoder.state_dict()))
    (maps, grads, nd, state), (maps_c, grads_c, nd_c, state_c) = results
    th.testing.assert_close(maps_c, maps, rtol=1e-5, atol=1e-6)
    for grad_c, grad in zip(grads_c, grads, strict=True):
        th.testing.assert_close(grad_c, grad, rtol=1e-4, atol=1e-5)
    th.testing.assert_close(nd_c, nd, rtol=1e-5, atol=0)
    assert state_c.keys() == state.keys()
    for key in state:
        th.testing.assert_close(state_c[key], state[key], rtol=1e-4, atol=1e-5)


def test_agents_compile_what_gains():
    """On a CPU: the heads always; a conv stack unless it mixes on the host (its op needs the host)."""
    assert agent("td3_alix", True).encoder._compiled_stack is None
    noaug = TD3NoAug("CnnPolicy", gym.make("pixel-reach"), compile=True, **TINY)
    assert noaug.encoder._compiled_stack is not None
    for model in (noaug, agent("dqn_alix", True)):
        heads = model.policy.compiled_heads
        assert heads and all(model.policy.get_submodule(h)._compiled_call_impl is not None for h in heads)


def s_trajectory(compile: bool, updates: int) -> np.ndarray:
    """S after each of ``updates`` updates from a replay of 200 seeded random steps."""
    model = agent("td3_alix", compile, learning_starts=10_000)
    model.learn(200)  # random actions only: no update before learning_starts
    model.set_logger(configure(None, [""]))
    set_random_seed(1)
    shift = model.encoder.adaptive_shift
    trajectory = []
    for _ in range(updates):
        model.train(gradient_steps=1, batch_size=TINY["batch_size"])
        trajectory.append(float(shift.S))
    return np.array(trajectory)


@pytest.mark.slow
def test_compiled_s_trajectory_within_one_percent_of_eager():
    """500 seeded updates from the same replay: S of the compiled run within 1% of eager at every one."""
    eager, compiled = s_trajectory(False, 500), s_trajectory(True, 500)
    assert np.ptp(eager) > 0.05, "S should move over 500 updates"
    relative = np.abs(compiled - eager) / np.abs(eager)
    assert relative.max() <= 0.01, f"largest relative gap {relative.max():.4f} at update {relative.argmax()}"


def test_compiled_model_saves_loads_and_trains_on(tmp_path):
    model = agent("td3_alix", True, train_freq=1)
    model.learn(TINY["learning_starts"] + 4)
    model.save(tmp_path / "model")
    loaded = TD3ALIX.load(tmp_path / "model", env=gym.make("pixel-reach"))
    assert loaded.compile and loaded.actor._compiled_call_impl is not None  # compiled again on load
    for key, value in trained_state(model).items():
        assert th.equal(trained_state(loaded)[key], value), key
    obs = model.get_env().reset()
    np.testing.assert_allclose(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0], atol=1e-6
    )
    loaded.learn(4, reset_num_timesteps=False)  # continues with a fresh buffer, then trains
    eager = TD3ALIX.load(tmp_path / "model", env=gym.make("pixel-reach"), custom_objects={"compile": False})
    assert not eager.compile and eager.actor._compiled_call_impl is None


def test_compile_is_refused_without_a_cpp_compiler(monkeypatch):
    monkeypatch.setattr(inductor_config.cpp, "cxx", ("/nonexistent/g++",))
    with pytest.raises(ValueError) as error:
        agent("td3_alix", True)
    assert (error.value.name, error.value.value) == (
        "compile",
        True,
    ) and "C++ compiler" in error.value.allowed
    assert "\n" not in str(error.value)
    agent("td3_alix", False)  # the default needs none
    with pytest.raises(ValueError, match="runs on 'cpu' or 'cuda' devices, not 'meta'"):
        check_compile(th.device("meta"))


def test_compile_is_checked_as_a_bool():
    with pytest.raises(ValueError, match=r"compile = 'yes'.*bool"):
        agent("dqn_alix", "yes")


@pytest.mark.slow
def test_train_py_refuses_compile_without_a_compiler(tmp_path):
    """``-params compile:True`` where no C++ compiler can be found: one line naming compile, exit 2."""
    code = (
        "import torch._inductor.config as c; c.cpp.cxx = ('/nonexistent/g++',); "
        "import sys; from sb3_alix.runs.train import main; "
        "sys.exit(main(['--algo', 'td3_alix', '--env', 'pixel-reach', '-n', '50', '-f', sys.argv[1], "
        "'-params', 'compile:True']))"
    )
    result = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True)
    assert result.returncode == 2, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert "compile = True" in last and "C++ compiler" in last, result.stderr
    assert not any(tmp_path.iterdir()), "nothing is written before the check"


@pytest.mark.slow
def test_several_compiled_agents_in_one_process():
    """Each agent compiles its networks' functions once per shape and mode (acting, update, TD target):
    four agents at four batch sizes pass dynamo's default limit of 8 graphs per function, which
    ``fullgraph`` would turn into an error (``compiling.allow_recompiles`` raises it)."""
    for batch_size in (8, 12, 16, 20):
        model = TD3NoAug(
            "CnnPolicy", gym.make("pixel-reach"), compile=True, **{**TINY, "batch_size": batch_size}
        )
        model.learn(TINY["learning_starts"] + 2)
        assert model._n_updates >= 1
