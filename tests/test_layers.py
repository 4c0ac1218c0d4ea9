"""The A-LIX layers against hand-derived values."""

import math

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_alix.layers import (
    ALIX,
    LIX,
    AdaptiveRandomShift,
    AdaptiveShift,
    NDProbe,
    RandomShift,
    interpolation_matrices,
    lix_shift,
    nd_score,
    regularization,
)
from sb3_alix.recipes import PRESETS, recipe


def bilinear_by_hand(z: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """The paper's section 4.2 formula, one position at a time, on a replicate-padded map."""
    _, _, height, width = z.shape
    out = np.zeros_like(z)
    for i in range(height):
        for j in range(width):
            y, x = i + dy, j + dx
            y0, x0 = math.floor(y), math.floor(x)
            ay, ax = y - y0, x - x0

            def read(r, c):
                return z[:, :, min(max(r, 0), height - 1), min(max(c, 0), width - 1)]

            out[:, :, i, j] = (
                read(y0, x0) * (1 - ay) * (1 - ax)
                + read(y0, x0 + 1) * (1 - ay) * ax
                + read(y0 + 1, x0) * ay * (1 - ax)
                + read(y0 + 1, x0 + 1) * ay * ax
            )
    return out


@pytest.mark.parametrize("dx,dy", [(0.3, -0.7), (-2.4, 1.9), (1.0, 0.5), (2.5, -2.5)])
def test_lix_matches_bilinear_formula(dx, dy):
    z = th.randn(2, 3, 7, 6, dtype=th.float64)
    got = lix_shift(z, th.tensor([dx, dy], dtype=th.float64))
    np.testing.assert_allclose(got.numpy(), bilinear_by_hand(z.numpy(), dx, dy), atol=1e-12)


def test_lix_zero_shift_is_identity():
    z = th.randn(4, 5, 9, 9)
    assert th.allclose(lix_shift(z, th.zeros(2)), z, atol=1e-6)


@pytest.mark.parametrize("dx,dy", [(1, 0), (0, -2), (-1, 2), (3, 3)])
def test_lix_integer_shift_is_replicate_translation(dx, dy):
    z = th.randn(2, 3, 8, 8)
    rows = (th.arange(8) + dy).clamp(0, 7)
    cols = (th.arange(8) + dx).clamp(0, 7)
    expected = z[:, :, rows][:, :, :, cols]
    assert th.allclose(lix_shift(z, th.tensor([float(dx), float(dy)])), expected, atol=1e-6)


def test_lix_per_sample_equals_per_batch_on_each_sample():
    z = th.randn(3, 2, 6, 6, dtype=th.float64)
    shifts = th.tensor([[0.2, -1.3], [1.7, 0.4], [-0.9, -0.1]], dtype=th.float64)
    got = lix_shift(z, shifts)
    for b in range(3):
        assert th.allclose(got[b : b + 1], lix_shift(z[b : b + 1], shifts[b]))


@pytest.mark.parametrize("shift", [th.tensor([0.6, -1.1]), th.tensor([[0.6, -1.1], [-2.0, 0.25]])])
def test_lix_backward_is_the_transpose_of_forward(shift):
    z = th.randn(2, 2, 5, 5, dtype=th.float64, requires_grad=True)
    shift = shift.double()
    assert th.autograd.gradcheck(lambda t: lix_shift(t, shift), (z,))
    # <L z, g> == <z, L^T g> with L^T computed by autograd
    g = th.randn(2, 2, 5, 5, dtype=th.float64)
    (lt_g,) = th.autograd.grad(lix_shift(z, shift), z, g)
    assert th.allclose((lix_shift(z, shift) * g).sum(), (z * lt_g).sum())


@pytest.mark.parametrize("size", [2, 3, 5, 8])
def test_lix_shared_shift_form_equals_per_sample_form(size):
    """The fast per-batch form (lerp passes + hand-written adjoint) against the matrix form,
    values and gradients, for shifts up to and beyond the map size."""
    gen = th.Generator().manual_seed(size)
    for _ in range(10):
        shift = (th.rand(2, generator=gen, dtype=th.float64) * 2 - 1) * (size + 1)
        z = th.randn(3, 2, size, size + 1, dtype=th.float64, generator=gen, requires_grad=True)
        g = th.randn(3, 2, size, size + 1, dtype=th.float64, generator=gen)
        shared = lix_shift(z, shift)
        per_sample = lix_shift(z, shift.expand(3, 2))
        assert th.allclose(shared, per_sample, atol=1e-12)
        (g_shared,) = th.autograd.grad(shared, z, g)
        (g_per_sample,) = th.autograd.grad(per_sample, z, g)
        assert th.allclose(g_shared, g_per_sample, atol=1e-12)


def test_lix_per_sample_grouped_form_equals_matrix_form():
    """Per-sample shifts (grouped by integer parts, lerp passes) against A_y @ z @ A_x^T."""
    gen = th.Generator().manual_seed(0)
    z = th.randn(40, 2, 9, 7, dtype=th.float64, generator=gen, requires_grad=True)
    shifts = (th.rand(40, 2, generator=gen, dtype=th.float64) * 2 - 1) * 2.9  # many groups
    a_y = interpolation_matrices(9, shifts[:, 1]).unsqueeze(1)
    a_x = interpolation_matrices(7, shifts[:, 0]).unsqueeze(1)
    expected = a_y @ z @ a_x.transpose(-1, -2)
    got = lix_shift(z, shifts)
    assert th.allclose(got, expected, atol=1e-12)
    g = th.randn_like(got)
    (g_got,) = th.autograd.grad(got, z, g)
    (g_expected,) = th.autograd.grad(expected, z, g)
    assert th.allclose(g_got, g_expected, atol=1e-12)


def test_lix_rejects_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        lix_shift(th.zeros(2, 3, 4), th.zeros(2))
    with pytest.raises(ValueError, match=r"\(2,\) or \(2, 2\)"):
        lix_shift(th.zeros(2, 3, 4, 4), th.zeros(3, 2))


def test_lix_layer_only_active_in_train_mode():
    layer = LIX(radius=2.0)
    z = th.randn(2, 3, 8, 8)
    layer.eval()
    assert th.equal(layer(z), z)
    layer.train()
    assert not th.allclose(layer(z), z)
    layer.eval()
    with regularization(layer, True):
        assert not th.allclose(layer(z), z)
    layer.train()
    with regularization(layer, False):
        assert th.equal(layer(z), z)
    assert layer.override is None
    assert layer.fixed_radius == layer.radius() == 2.0
    with pytest.raises(ValueError) as refused:
        LIX(radius=-0.5)
    assert (refused.value.name, refused.value.value) == ("radius", -0.5) and ">= 0" in refused.value.allowed


def test_lix_mixes_only_within_radius():
    """A single hot pixel spreads at most ceil(S) pixels away."""
    z = th.zeros(1, 1, 11, 11)
    z[0, 0, 5, 5] = 1.0
    layer = LIX(radius=0.8, per_sample=True)
    for _ in range(20):
        out = layer(z)
        nz = out[0, 0].nonzero()
        assert (nz - 5).abs().max() <= 1
        assert math.isclose(out.sum().item(), 1.0, rel_tol=1e-5)


# ---------------------------------------------------------------- ND
def checkerboard(n: int) -> th.Tensor:
    i, j = th.meshgrid(th.arange(n), th.arange(n), indexing="ij")
    return (1 - 2 * ((i + j) % 2)).double().view(1, 1, n, n)


def test_nd_constant_map_is_zero():
    assert nd_score(th.full((4, 3, 6, 6), 2.5)).item() == pytest.approx(0.0, abs=1e-12)
    assert nd_score(th.full((4, 3, 6, 6), 2.5), form="paper").item() == pytest.approx(0.0, abs=1e-12)


def test_nd_checkerboard_hand_derived():
    """4x4 +1/-1 checkerboard, replicate borders, 8 neighbours per position.

    Interior and corner positions: the 4 axial neighbours have the opposite sign (squared
    difference 4 each), the 4 diagonal ones the same sign: noise = 16/8 = 2. Edge (non-corner)
    positions: replication turns one more neighbour into an opposite sign: noise = 20/8 = 2.5.
    Every neighbour has square 1, so signal = 1. There are 8 edge and 8 other positions:
    released ND = (8 log 3 + 8 log 3.5) / 16, paper ND = (8 * 2 + 8 * 2.5) / 16 = 2.25.
    """
    board = checkerboard(4)
    assert nd_score(board).item() == pytest.approx((math.log(3) + math.log(3.5)) / 2, rel=1e-6)
    assert nd_score(board, form="paper").item() == pytest.approx(2.25, rel=1e-6)
    # large boards: interior dominates -> log 3
    assert nd_score(checkerboard(64)).item() == pytest.approx(math.log(3), rel=0.01)


def test_nd_smooth_ramp_is_small():
    ramp = (1.0 + 0.01 * th.arange(20.0)).view(1, 1, 1, 20).expand(2, 3, 20, 20)
    assert nd_score(ramp).item() < 1e-3
    assert nd_score(ramp).item() < nd_score(checkerboard(20)).item() / 1000


def test_nd_batch_mean_first():
    """Opposite gradients across the batch cancel before ND is measured (released code)."""
    g = th.randn(1, 2, 6, 6)
    assert nd_score(th.cat([g, -g])).item() == pytest.approx(0.0, abs=1e-12)
    assert nd_score(th.cat([g, -g]), batch_mean=False).item() > 0.1


@pytest.mark.parametrize("form", ["released", "paper"])
def test_nd_zero_gradient_is_finite(form):
    assert nd_score(th.zeros(3, 2, 5, 5), form=form).item() == 0.0


def test_nd_unknown_form():
    with pytest.raises(ValueError, match="released"):
        nd_score(th.zeros(1, 1, 3, 3), form="mine")


# ---------------------------------------------------------------- dual update
def test_dual_step_raises_s_when_nd_above_target_and_lowers_it_below():
    shift = AdaptiveShift(initial_shift=1.0, nd_target=0.5, lr=0.01)
    shift.dual_step(th.tensor(0.9))
    assert shift.S.item() > 1.0
    shift = AdaptiveShift(initial_shift=1.0, nd_target=0.5, lr=0.01)
    shift.dual_step(th.tensor(0.1))
    assert shift.S.item() < 1.0


def test_dual_step_clamps_to_bounds():
    shift = AdaptiveShift(initial_shift=2.45, nd_target=0.5, lr=0.1, max_shift=2.5)
    for _ in range(10):
        shift.dual_step(th.tensor(3.0))
    assert shift.S.item() == 2.5
    for _ in range(100):
        shift.dual_step(th.tensor(0.0))
    assert shift.S.item() == 0.0


def test_dual_step_equals_torch_adam_on_the_dual_gradient():
    rng = np.random.default_rng(0)
    nds = rng.uniform(0.0, 1.2, size=50)
    ours = AdaptiveShift(initial_shift=1.25, nd_target=0.535, lr=5e-3, betas=(0.5, 0.999), max_shift=1e9)
    s = th.nn.Parameter(th.tensor(1.25, dtype=th.float32))
    adam = th.optim.Adam([s], lr=5e-3, betas=(0.5, 0.999))
    for nd in nds:
        ours.dual_step(th.tensor(nd, dtype=th.float32))
        s.grad = th.tensor(0.535 - nd, dtype=th.float32)
        adam.step()
    assert ours.S.item() == pytest.approx(s.item(), rel=1e-5)


def test_dual_step_ignores_non_finite_nd():
    shift = AdaptiveShift(initial_shift=1.0)
    for bad in (float("nan"), float("inf")):
        shift.dual_step(th.tensor(bad))
    assert shift.S.item() == 1.0 and shift.adam_steps.item() == 0
    assert th.isfinite(shift.adam_m) and th.isfinite(shift.adam_v)


def test_adaptive_shift_rejects_bad_arguments():
    with pytest.raises(ValueError, match="initial_shift"):
        AdaptiveShift(initial_shift=3.0, max_shift=2.5)
    with pytest.raises(ValueError, match="lr"):
        AdaptiveShift(lr=0.0)


def test_presets_convert_released_code_exactly():
    released = PRESETS["released"].shift
    assert released.initial_shift == pytest.approx(0.5 * 2.5)
    assert released.lr == pytest.approx(2e-3 * 2.5)
    assert released.nd_target == 0.535
    assert (PRESETS["paper"].shift.nd_target, PRESETS["atari"].shift.nd_target) == (0.635, 0.75)
    assert PRESETS["atari"].alix_layers == "last"
    shift = AdaptiveShift(**PRESETS["released"].shift.as_kwargs())
    assert (shift.S.item(), shift.nd_target, shift.lr, shift.betas, shift.max_shift) == (
        1.25,
        0.535,
        2.5 * 2e-3,
        (0.5, 0.999),
        2.5,
    )
    assert recipe(None, "drqv2") is PRESETS["released"] and recipe(None, "atari") is PRESETS["atari"]
    with pytest.raises(ValueError, match=r"^preset = 'mine': must be one of 'released', 'paper', 'atari'$"):
        recipe("mine")


def test_probe_drives_s_through_backward_and_can_be_paused():
    shift = AdaptiveShift(initial_shift=1.0, nd_target=0.1, lr=0.05)
    probe = NDProbe(shift)
    layer = ALIX(shift)
    z = th.randn(4, 2, 8, 8, requires_grad=True)
    out = probe(layer(z))
    out.backward(th.randn_like(out))  # white noise gradient: ND ~ log(3) > 0.1
    assert shift.S.item() > 1.0
    assert probe.last_nd.item() > 0.1
    s_before = shift.S.item()
    probe.steps_paused = True
    out = probe(layer(z))
    out.backward(th.randn_like(out))
    assert shift.S.item() == s_before
    assert probe.pop_mean_nd() > 0.1 and probe.pop_mean_nd() is None


def test_probe_zero_gradient_keeps_s_finite():
    shift = AdaptiveShift(initial_shift=1.0, nd_target=0.5)
    probe = NDProbe(shift)
    z = th.randn(2, 2, 6, 6, requires_grad=True)
    for _ in range(5):
        probe(z).backward(th.zeros(2, 2, 6, 6))
    assert math.isfinite(shift.S.item()) and 0.0 <= shift.S.item() <= 2.5
    assert shift.S.item() < 1.0  # ND 0 < target: S falls


def test_probe_inactive_in_eval_and_no_grad():
    shift = AdaptiveShift()
    probe = NDProbe(shift).eval()
    z = th.randn(2, 2, 6, 6, requires_grad=True)
    probe(z).sum().backward()
    assert probe.last_nd is None and shift.adam_steps.item() == 0


def test_probe_without_shift_measures_every_log_every_th_pass():
    probe = NDProbe(log_every=3)
    z = th.randn(2, 2, 6, 6, requires_grad=True)
    measured = []
    for _ in range(7):
        probe.last_nd = None
        probe(z).backward(th.randn(2, 2, 6, 6))
        measured.append(probe.last_nd is not None)
    assert measured == [True, False, False, True, False, False, True]
    assert probe.backward_passes == 7 and probe._nd_count == 3
    shift = AdaptiveShift(initial_shift=1.0)
    probe = NDProbe(shift, log_every=3)  # an S to step: every pass
    for _ in range(4):
        probe(z).backward(th.randn(2, 2, 6, 6))
    assert probe._nd_count == 4 and shift.adam_steps.item() == 4


def test_probe_measures_the_announced_pass_then_resumes_its_count():
    """measure_next overrides the pass-count rule for one backward pass (both ways); take_last_nd
    hands out the latest measurement once; a probe without a shift never moves an S."""
    probe = NDProbe(log_every=3)
    z = th.randn(2, 2, 6, 6, requires_grad=True)
    measured = []
    for announce in (False, True, None, None, True, None):
        if announce is not None:
            probe.measure_next(announce)
        probe(z).backward(th.randn(2, 2, 6, 6))
        measured.append(probe.take_last_nd() is not None)
    # pass 0 (rule: yes) told no, pass 1 (rule: no) told yes, passes 2, 3 by the rule, 4 told yes, 5 rule
    assert measured == [False, True, False, True, True, False]
    assert probe.take_last_nd() is None and probe.backward_passes == 6
    shift = AdaptiveShift(initial_shift=1.0)
    layer = ALIX(shift)
    probe = NDProbe()
    probe.measure_next(True)
    out = probe(layer(z))
    out.backward(th.randn_like(out))
    assert probe.last_nd is not None and shift.adam_steps.item() == 0 and shift.S.item() == 1.0


def test_batch_mean_by_chunks_equals_one_float64_mean(monkeypatch):
    """nd_score's float64 batch mean in several chunks: bit for bit ``grad.double().mean(0)``
    here; the probe's float32 mean agrees to float32 rounding."""
    from sb3_alix import layers

    monkeypatch.setattr(layers, "_MEAN_CHUNK_ELEMENTS", 3 * 2 * 5 * 5)  # 3 samples per chunk
    grad = th.randn(16, 2, 5, 5, generator=th.Generator().manual_seed(0)) * th.logspace(-3, 3, 16).view(
        16, 1, 1, 1
    )
    assert th.equal(layers._batch_mean_float64(grad), grad.double().mean(0))
    for form in ("released", "paper"):
        assert nd_score(grad, form).item() == pytest.approx(
            nd_score(grad, form, float64_mean=False).item(), rel=1e-5
        )


def test_alix_radius_follows_s():
    shift = AdaptiveShift(initial_shift=0.0)
    layer = ALIX(shift)
    z = th.randn(2, 2, 6, 6)
    assert th.allclose(layer(z), z, atol=1e-6)  # S = 0: no mixing
    shift.S.fill_(2.0)
    assert not th.allclose(layer(z), z)


# ---------------------------------------------------------------- image shifts
def test_random_shift_is_integer_translation_with_replicate_borders():
    th.manual_seed(0)
    x = th.rand(6, 3, 10, 10)
    out = RandomShift(pad=2)(x)
    for b in range(6):
        matches = [
            (dx, dy)
            for dx in range(-2, 3)
            for dy in range(-2, 3)
            if th.allclose(out[b], lix_shift(x[b : b + 1], th.tensor([float(dx), float(dy)]))[0], atol=1e-6)
        ]
        assert matches, f"sample {b} is not an integer replicate translation within the pad"
    assert th.equal(RandomShift(pad=2).eval()(x), x)


def test_adaptive_random_shift_uses_s():
    shift = AdaptiveShift(initial_shift=0.0, max_shift=4.0)
    aug = AdaptiveRandomShift(shift)
    x = th.rand(3, 3, 12, 12)
    assert th.allclose(aug(x), x, atol=1e-6)
    shift.S.fill_(3.0)
    assert not th.allclose(aug(x), x)


@settings(max_examples=60, deadline=None)
@given(
    scale=st.sampled_from([0.0, 1e-30, 1e-12, 1.0, 1e12, 1e30]),
    seed=st.integers(0, 2**16),
    form=st.sampled_from(["released", "paper"]),
)
def test_nd_and_s_stay_finite_for_zero_tiny_and_huge_gradients(scale, seed, form):
    gen = th.Generator().manual_seed(seed)
    grad = th.randn(4, 3, 6, 6, generator=gen) * scale
    nd = nd_score(grad, form=form)
    assert th.isfinite(nd) and nd >= 0
    shift = AdaptiveShift(initial_shift=1.0)
    probe = NDProbe(shift)
    z = th.randn(4, 3, 6, 6, requires_grad=True)
    for _ in range(3):
        probe(z).backward(grad)
    assert math.isfinite(shift.S.item()) and shift.min_shift <= shift.S.item() <= shift.max_shift
    assert all(th.isfinite(t) for t in (shift.adam_m, shift.adam_v))
