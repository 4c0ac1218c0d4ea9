"""The offline experiment's inputs (``python -m sb3_alix.analysis.offline``, :class:`OfflineConfig`): each
bad one refused with one line naming the field, its value and what is allowed, before anything is
collected or written."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch as th
from refusals import refusal_of

from sb3_alix.analysis.offline import PROG, OfflineConfig, main
from sb3_alix.checks import BadArgument

# (command line, the same values as config fields (None: options of the command only), the field, its
# value, a part of what is allowed)
BAD_INPUTS = [
    (["--batch-size", "-1"], {"batch_size": -1}, "batch_size", -1, "an int >= 1"),
    (["--transitions", "0"], {"transitions": 0}, "transitions", 0, "an int >= 1"),
    (["--transitions", "64"], {"transitions": 64}, "transitions", 64, "an int >= 500 for fixed_batch = 256"),
    (
        ["--transitions", "1200", "--fixed-batch", "1100"],
        {"transitions": 1200, "fixed_batch": 1100},
        "transitions",
        1200,
        "an int >= 1500 for fixed_batch = 1100",
    ),
    (["--heldout-transitions", "400"], {"heldout_transitions": 400}, "heldout_transitions", 400, ">= 500"),
    (["--eval-steps", "0"], {"eval_steps": 0}, "eval_steps", 0, "an int >= 1"),
    (["--improve-steps", "-3"], {"improve_steps": -3}, "improve_steps", -3, "an int >= 1"),
    (["--fixed-batch", "1"], {"fixed_batch": 1}, "fixed_batch", 1, "an int >= 2"),
    (["--eval-episodes", "0"], {"eval_episodes": 0}, "eval_episodes", 0, "an int >= 1"),
    (["--log-every", "0"], {"log_every": 0}, "log_every", 0, "an int >= 1"),
    (["--heldout-transitions", "-1"], {"heldout_transitions": -1}, "heldout_transitions", -1, "an int >= 0"),
    (["--image-size", "8"], {"image_size": 8}, "image_size", 8, "an int in [15, 480]"),
    (["--image-size", "481"], {"image_size": 481}, "image_size", 481, "an int in [15, 480]"),
    (["--seeds", "0", "0"], {"seeds": (0, 0)}, "seeds", (0, 0), "distinct ints >= 0"),
    (["--seeds", "-1"], {"seeds": (-1,)}, "seeds", (-1,), "distinct ints >= 0"),
    (["--seeds", "4293968"], {"seeds": (4293968,)}, "seeds", (4293968,), "ints in [0, 4293967]"),
    (["--data-seed", "-1"], {"data_seed": -1}, "data_seed", -1, "an int >= 0"),
    (["--data-seed", "42948"], {"data_seed": 42948}, "data_seed", 42948, "an int in [0, 42947]"),
    (
        ["--agents", "frozen_pretrained"],
        {"agents": ("frozen_pretrained",)},
        "agents",
        ("frozen_pretrained",),
        "with 'augmented'",
    ),
    (["--device", "gpu"], {"device": "gpu"}, "device", "gpu", "'auto' or a torch device here: cpu"),
    (["--gamma", "1.5"], {"gamma": 1.5}, "gamma", 1.5, "a number in [0, 1]"),
    (["--episode-seconds", "0"], {"episode_seconds": 0.0}, "episode_seconds", 0.0, "a number > 0 or None"),
    (["--threads", "0"], None, "--threads", 0, ">= 1"),
    (["--workers", "0"], None, "--workers", 0, ">= 1"),
]  # fmt: skip
# rejected by the parser: (command line, parts of the line)
UNREAD = [
    (["--batch-size", "2.5"], ("--batch-size", "'2.5'", "an int")),
    (["--lr", "fast"], ("--lr", "'fast'", "a number")),
    (["--agents", "alx"], ("--agents", "'alx'", "invalid choice")),
    (["--paper-scale", "--seed", "1"], ("unrecognized arguments", "--seed 1")),
]


def refusal(tmp_path, capsys, argv: list[str]) -> str:
    """The one stderr line of the command refusing ``argv``; nothing collected or written."""
    assert main([*argv, "--out", str(tmp_path / "out"), "--cache-dir", str(tmp_path / "cache")]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{PROG}: error: "), lines
    assert list(tmp_path.iterdir()) == []
    return lines[0]


def named(field: str) -> str:
    """How a refusal names ``field``: with its option, ``seeds (--seeds)``, or the option alone."""
    return field if field.startswith("--") else f"{field} (--{field.replace('_', '-')})"


@pytest.mark.parametrize(
    ("argv", "fields", "field", "value", "allowed"), BAD_INPUTS, ids=[" ".join(a) for a, *_ in BAD_INPUTS]
)
def test_command_and_config_refuse_bad_inputs_in_one_line(
    tmp_path, capsys, argv, fields, field, value, allowed
):
    line = refusal(tmp_path, capsys, argv)
    refused = refusal_of(line, PROG)
    assert (refused.name, refused.value) == (named(field), value) and allowed in refused.allowed
    if fields is not None:  # the constructor's refusal is that line
        with pytest.raises(BadArgument) as refused:
            OfflineConfig(**fields)
        assert (refused.value.name, refused.value.value) == (named(field), value)
        assert line == f"{PROG}: error: {refused.value}"


@pytest.mark.parametrize(("argv", "parts"), UNREAD, ids=[" ".join(a) for a, _ in UNREAD])
def test_command_refuses_what_it_cannot_read_in_one_line(tmp_path, capsys, argv, parts):
    line = refusal(tmp_path, capsys, argv)
    assert all(part in line for part in parts), line


@pytest.mark.parametrize(
    ("fields", "field", "allowed"),
    [
        ({"batch_size": 32.0}, "batch_size", "an int >= 1"),
        ({"transitions": True}, "transitions", "an int >= 1"),
        ({"seeds": [0]}, "seeds", "a non-empty tuple of distinct ints >= 0"),
        ({"seeds": ()}, "seeds", "a non-empty tuple of distinct ints >= 0"),
        ({"seeds": (0, 1.0)}, "seeds", "a non-empty tuple of distinct ints >= 0"),
        ({"agents": ()}, "agents", "a non-empty tuple of augmented, non_augmented, alix"),
        ({"agents": ("alx",)}, "agents", "a non-empty tuple of augmented, non_augmented, alix"),
        ({"gamma": float("nan")}, "gamma", "a number in [0, 1]"),
        ({"lr": 0.0}, "lr", "a number > 0"),
        ({"tau": 0}, "tau", "a number in (0, 1]"),
        ({"actor_std": -0.1}, "actor_std", "a number >= 0"),
        ({"hidden_dim": 0}, "hidden_dim", "an int >= 1"),
        ({"episode_seconds": float("inf")}, "episode_seconds", "a number > 0 or None"),
        ({"scale": 1}, "scale", "a string"),
        ({"fast_render": 1}, "fast_render", "a bool"),
        ({"device": 0}, "device", "'auto' or a torch device here"),
        (
            {"transitions": 35, "episode_seconds": 0.2, "fixed_batch": 31, "heldout_transitions": 0},
            "transitions",
            "an int >= 40 for fixed_batch = 31 (the fixed batch takes transitions of completed 10-step "
            "episodes: 35 have 30), or fixed_batch <= 30",
        ),
    ],
)
def test_config_refuses_bad_fields_from_python(fields, field, allowed):
    with pytest.raises(BadArgument) as refused:
        OfflineConfig(**fields)
    name = "scale" if field == "scale" else named(field)
    assert (refused.value.name, refused.value.value) == (name, fields[field])
    assert refused.value.allowed.startswith(allowed) and "\n" not in str(refused.value)


def test_config_accepts_its_limits():
    small = OfflineConfig(transitions=500, fixed_batch=16, heldout_transitions=0, image_size=15)
    assert small.image_size == 15
    assert OfflineConfig(data_seed=42947, seeds=(4293967,), image_size=480).data_seed == 42947
    assert OfflineConfig(image_size=8, agents=("proprioceptive",)).image_size == 8  # no encoder
    numpy = OfflineConfig(
        seeds=(np.int64(3),), batch_size=np.int64(8), gamma=np.float32(0.5), fast_render=np.True_
    )
    assert numpy.seeds == (3,) and numpy.batch_size == 8 and numpy.gamma == 0.5 and numpy.fast_render is True
    assert (type(numpy.seeds[0]), type(numpy.batch_size), type(numpy.gamma)) == (int, int, float)  # env seeds
    tiny = OfflineConfig(transitions=35, episode_seconds=0.2, fixed_batch=30, heldout_transitions=30)
    assert tiny.fixed_batch == 30
    assert OfflineConfig(device="cpu").device == "cpu"


MISSING_CUDA = [f"cuda:{th.cuda.device_count()}"] + ([] if th.cuda.is_available() else ["cuda"])


@pytest.mark.parametrize("device", MISSING_CUDA)
def test_a_cuda_device_this_machine_lacks_is_refused_before_any_data(tmp_path, device):
    """A real process at the paper's scale: one line in seconds, not a collected dataset and then
    torch's AssertionError."""
    argv = ["--paper-scale", "--device", device, "--out", "out", "--cache-dir", "cache"]
    result = subprocess.run(
        [sys.executable, "-m", "sb3_alix.analysis.offline", *argv],
        cwd=tmp_path,
        env=os.environ | {"MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.splitlines()
    refused = refusal_of(line, PROG)
    assert (refused.name, refused.value) == ("device (--device)", device)
    assert refused.allowed.startswith("'auto' or a torch device here: cpu")
    assert ("cuda" in refused.allowed.partition(" here: ")[2]) == th.cuda.is_available()
    assert list(tmp_path.iterdir()) == []
