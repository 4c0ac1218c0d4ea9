"""The pure measurements of sb3_alix.diagnostics against hand-computed values."""

import math

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_alix.diagnostics import (
    SelfOverfittingDetector,
    channel_grid,
    discounted_returns,
    encoder_jacobian_frobenius,
    pearson,
    q_stats,
    td_loss_split,
)


def test_pearson_known_values():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert pearson(x, 2 * x + 1) == pytest.approx(1.0)
    assert pearson(x, -3 * x) == pytest.approx(-1.0)
    # dx = dy-permuted [-1.5, -.5, .5, 1.5]: dot 4, both squared norms 5 -> 0.8
    assert pearson(x, np.array([1.0, 3.0, 2.0, 4.0])) == pytest.approx(0.8)
    assert pearson(th.tensor([[1.0], [2.0], [3.0]]), [1.0, 2.0, 3.0]) == pytest.approx(1.0)


def test_pearson_degenerate_inputs():
    assert pearson([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]) == 0.0
    assert pearson([5.0, 5.0], [2.0, 2.0]) == 0.0
    assert math.isnan(pearson([1.0, math.nan, 2.0], [1.0, 2.0, 3.0]))
    with pytest.raises(ValueError):
        pearson([1.0], [1.0])
    with pytest.raises(ValueError):
        pearson([1.0, 2.0], [1.0, 2.0, 3.0])


def test_discounted_returns_with_termination_truncation_and_open_tail():
    rewards = [1.0, 0.0, 2.0, 1.0, 1.0, 5.0, 5.0]
    dones = [0, 0, 1, 0, 1, 0, 0]  # SB3 sets dones for truncations too
    truncations = [0, 0, 0, 0, 1, 0, 0]
    returns, valid = discounted_returns(rewards, dones, truncations, gamma=0.5)
    # episode 1 terminates: 2; 0 + .5 * 2 = 1; 1 + .5 * 1 = 1.5
    # episode 2 is truncated, not bootstrapped: 1; 1 + .5 * 1 = 1.5; the last two are still running
    np.testing.assert_allclose(returns[:5], [1.5, 1.0, 2.0, 1.5, 1.0])
    assert valid.tolist() == [True] * 5 + [False] * 2
    assert np.isnan(returns[5:]).all()
    # a truncation flagged only in the timeouts array also ends the episode
    returns, valid = discounted_returns([1.0, 1.0, 1.0], [0, 0, 0], [0, 1, 0], gamma=1.0)
    np.testing.assert_allclose(returns[:2], [2.0, 1.0])
    assert valid.tolist() == [True, True, False]
    _, valid = discounted_returns([1.0, 2.0], [0, 0], [0, 0], gamma=0.9)
    assert not valid.any()


def test_jacobian_of_a_linear_map_is_its_weight_norm():
    th.manual_seed(0)
    weight = th.randn(7, 12, dtype=th.float64)

    def linear(x):
        return x.flatten(1) @ weight.T

    obs = th.randn(5, 3, 2, 2, dtype=th.float64)
    exact = encoder_jacobian_frobenius(linear, obs, n_probes=None)
    assert exact == pytest.approx(th.linalg.matrix_norm(weight).item(), rel=1e-10)
    gen = th.Generator().manual_seed(1)
    estimate = encoder_jacobian_frobenius(linear, obs, n_probes=400, generator=gen)
    assert estimate == pytest.approx(exact, rel=0.1)


def test_hutchinson_matches_exact_on_a_small_conv_and_leaves_the_global_rng():
    th.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(2, 3, 3), nn.ReLU(), nn.Conv2d(3, 4, 3, stride=2)).double()
    obs = th.rand(4, 2, 9, 9, dtype=th.float64)
    exact = encoder_jacobian_frobenius(net, obs, n_probes=None)
    state = th.get_rng_state()
    estimate = encoder_jacobian_frobenius(net, obs, n_probes=200, generator=th.Generator().manual_seed(3))
    assert th.equal(state, th.get_rng_state())
    assert estimate == pytest.approx(exact, rel=0.05)
    assert all(p.grad is None for p in net.parameters())
    with pytest.raises(ValueError):
        encoder_jacobian_frobenius(net, obs, n_probes=0)


def test_td_loss_split_and_q_stats():
    q = th.tensor([[1.0], [2.0], [3.0], [4.0]])
    target = th.tensor([[0.0], [2.0], [5.0], [4.0]])
    rewards = th.tensor([[0.0], [1.0], [0.0], [2.0]])
    zero, nonzero = td_loss_split(q, target, rewards)
    assert zero == pytest.approx((1.0 + 4.0) / 2) and nonzero == 0.0
    # two heads: errors averaged over heads; head 2 is off by 1 everywhere
    zero, nonzero = td_loss_split(th.cat([q, q + 1], dim=1), target, rewards)
    assert zero == pytest.approx((1.0 + 4.0 + 4.0 + 1.0) / 4) and nonzero == pytest.approx(0.5)
    zero, nonzero = td_loss_split(q, target, th.ones(4, 1))
    assert math.isnan(zero) and nonzero == pytest.approx(5 / 4)
    mean, std = q_stats([1.0, 2.0, 3.0])
    assert mean == pytest.approx(2.0) and std == pytest.approx(math.sqrt(2 / 3))


def test_self_overfitting_detector_needs_patience_consecutive_hits():
    detector = SelfOverfittingDetector(target_threshold=0.95, mc_threshold=0.5, patience=3)
    sequence = [(0.99, 0.1), (0.99, 0.2), (0.9, 0.1), (0.99, 0.1), (0.97, 0.4), (0.96, math.nan)]
    sequence += [(0.99, 0.0), (0.99, 0.0), (0.99, 0.0), (0.99, 0.0), (0.99, 0.6)]
    flags = [detector.update(t, m) for t, m in sequence]
    assert flags == [False] * 8 + [True, True, False]
    with pytest.raises(ValueError):
        SelfOverfittingDetector(patience=0)


def test_channel_grid_layout():
    maps = th.zeros(5, 3, 4)
    maps[0] = th.arange(12.0).reshape(3, 4)
    grid = channel_grid(maps, n_channels=5, columns=4)
    assert grid.shape == (2 * 4 - 1, 4 * 5 - 1)
    np.testing.assert_allclose(grid[:3, :4], np.arange(12.0).reshape(3, 4) / 11)
    assert (grid[:3, 5:9] == 0).all()  # a constant channel
    assert (grid[3] == 1).all() and grid.min() >= 0 and grid.max() <= 1
