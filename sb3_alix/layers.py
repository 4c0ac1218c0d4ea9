"""A-LIX building blocks in pure torch (no SB3, no gymnasium).

Paper: Cetin et al., "Stabilizing Off-Policy Deep Reinforcement Learning from Pixels", ICML 2022.

* :func:`lix_shift` -- local signal mixing with an explicit shift (section 4.2 formula).
* :class:`LIX` -- the layer with a fixed shift radius (pixels).
* :func:`nd_score` -- the normalised discontinuity score (section 3.3 eq. ND; eq. 2 for the log form).
* :class:`AdaptiveShift` -- the dual variable ``S`` and its own Adam state (eq. 3).
* :class:`ALIX` -- LIX whose radius is an :class:`AdaptiveShift`.
* :class:`NDProbe` -- identity forward; its backward measures ND of the incoming gradient (and, in
  the drop-in use of an encoder in a stock SB3 algorithm, steps ``S`` on it).
* :class:`RandomShift` / :class:`AdaptiveRandomShift` -- DrQ-v2 image augmentation (baselines).

Conventions. ``S`` is always the maximum shift radius in *pixels*: shifts are drawn uniformly in
``[-S, S]``; the numbers of each preset are in :mod:`sb3_alix.recipes`.

How the dual update works. The gradient of eq. 3 w.r.t. ``S`` is ``target - ND``; it needs only the
gradient map that backprop delivers to the last mixing layer. :class:`NDProbe` sits there and measures
ND inside its backward. Our agents then call the encoder's ``dual_step()`` right after the critic's
backward, in their ``train()`` (as sb3-contrib's TQC steps its entropy coefficient). In a stock SB3
algorithm, whose ``train()`` we do not own, the probe takes the step itself inside the backward (the
encoder's ``dual_step_in_backward``). ``S`` and the Adam moments are *buffers*, so no network optimizer
ever sees them, SB3's ``_update_learning_rate`` cannot overwrite their learning rate, the Polyak update
leaves them alone, and they are saved and loaded with the policy's ``state_dict`` by every SB3 algorithm
unchanged.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import torch as th
import torch.nn.functional as F
from torch import nn

from sb3_alix.checks import check_int, check_number, is_number, require

__all__ = [
    "ALIX",
    "LIX",
    "AdaptiveRandomShift",
    "AdaptiveShift",
    "NDProbe",
    "RandomShift",
    "device_form",
    "device_form_active",
    "interpolation_matrices",
    "lix_shift",
    "nd_score",
    "regularization",
    "sample_shifts",
]


# --------------------------------------------------------------------------------------------
# Local signal mixing (section 4.2)
# --------------------------------------------------------------------------------------------
def interpolation_matrices(size: int, shifts: th.Tensor) -> th.Tensor:
    """Matrices ``A`` with ``(A @ v)[i] = v`` bilinearly read at ``i + shift``, replicate borders.

    :param size: length of the axis.
    :param shifts: shape ``(...,)`` of real shifts in pixels.
    :return: shape ``(..., size, size)``; each row holds the two weights ``1 - a`` and ``a`` at
        ``clamp(floor(i + shift))`` and ``clamp(floor(i + shift) + 1)``.
    """
    pos = th.arange(size, device=shifts.device, dtype=shifts.dtype) + shifts.unsqueeze(-1)
    low = pos.floor()
    frac = pos - low
    low = low.long()
    i0 = low.clamp(0, size - 1)
    i1 = (low + 1).clamp(0, size - 1)
    mat = th.zeros(*shifts.shape, size, size, device=shifts.device, dtype=shifts.dtype)
    mat.scatter_add_(-1, i0.unsqueeze(-1), (1 - frac).unsqueeze(-1))
    mat.scatter_add_(-1, i1.unsqueeze(-1), frac.unsqueeze(-1))
    return mat


def _axis_slice(t: th.Tensor, dim: int, start: int, stop: int) -> th.Tensor:
    return t.narrow(dim, start, stop - start)


def _mix_axis(z: th.Tensor, f: int, a: float | th.Tensor, dim: int, out: th.Tensor) -> th.Tensor:
    """``out[i] = (1 - a) z[clamp(i + f)] + a z[clamp(i + f + 1)]`` along ``dim``.

    ``f`` is the integer part of the shift, ``a`` its fraction (a float, or a ``(n, 1, 1, 1)``
    tensor of per-sample fractions). Interior positions are one ``lerp`` of two offset views;
    positions whose both taps clamp to a border copy that border (replicate padding without a
    padded map). Needs ``-(n - 1) <= f <= n - 2``.
    """
    n = z.shape[dim]
    lo, hi = max(0, -f), min(n - 1, n - 2 - f)  # outputs whose two taps are both inside
    th.lerp(
        _axis_slice(z, dim, lo + f, hi + f + 1),
        _axis_slice(z, dim, lo + f + 1, hi + f + 2),
        a,
        out=_axis_slice(out, dim, lo, hi + 1),
    )
    if lo > 0:
        edge = _axis_slice(out, dim, 0, lo)
        edge.copy_(_axis_slice(z, dim, 0, 1).expand_as(edge))
    if hi < n - 1:
        edge = _axis_slice(out, dim, hi + 1, n)
        edge.copy_(_axis_slice(z, dim, n - 1, n).expand_as(edge))
    return out


def _mix_axis_adjoint(g: th.Tensor, f: int, a: float | th.Tensor, dim: int, out: th.Tensor) -> th.Tensor:
    """The transpose of :func:`_mix_axis`: each output gradient goes back onto its two taps."""
    n = g.shape[dim]
    lo, hi = max(0, -f), min(n - 1, n - 2 - f)
    first, last = lo + f, hi + f + 1  # input positions read by the interior outputs
    if first > 0:
        _axis_slice(out, dim, 0, first).zero_()
    if last < n - 1:
        _axis_slice(out, dim, last + 1, n).zero_()
    if last - first >= 2:  # positions read as the right tap of i - 1 and the left tap of i
        th.lerp(
            _axis_slice(g, dim, first + 1 - f, last - f),
            _axis_slice(g, dim, first - f, last - 1 - f),
            a,
            out=_axis_slice(out, dim, first + 1, last),
        )
    th.mul(_axis_slice(g, dim, lo, lo + 1), 1 - a, out=_axis_slice(out, dim, first, first + 1))
    th.mul(_axis_slice(g, dim, hi, hi + 1), a, out=_axis_slice(out, dim, last, last + 1))
    if lo > 0:
        _axis_slice(out, dim, 0, 1).add_(_axis_slice(g, dim, 0, lo).sum(dim, keepdim=True))
    if hi < n - 1:
        _axis_slice(out, dim, n - 1, n).add_(_axis_slice(g, dim, hi + 1, n).sum(dim, keepdim=True))
    return out


_SCRATCH: dict[tuple, th.Tensor] = {}


def _scratch_like(z: th.Tensor, role: str) -> th.Tensor:
    """A reused buffer for an intermediate that never outlives one mixing call (one per role,
    shape, dtype, memory format and device: a handful, the encoder's map shapes).

    Fresh multi-MB CPU allocations are page-faulted on first touch, which costs as much as a
    whole pass over the map; reusing the buffers removes that cost. They stay allocated (about
    55 MB per DrQ-v2 layer at batch 256) and are not meant for concurrent Python threads.
    """
    layout = _dense_format(z)
    key = (role, tuple(z.shape), z.dtype, z.device, layout)
    if key not in _SCRATCH:
        _SCRATCH[key] = th.empty_like(z, memory_format=layout)
    return _SCRATCH[key]


def _dense_format(z: th.Tensor) -> th.memory_format:
    """Channels-last for a channels-last map, else contiguous (what the mixing writes)."""
    if z.dim() == 4 and not z.is_contiguous() and z.is_contiguous(memory_format=th.channels_last):
        return th.channels_last
    return th.contiguous_format


def _dense(z: th.Tensor) -> th.Tensor:
    """``z`` itself if contiguous in either memory format, else a contiguous copy."""
    return z.contiguous(memory_format=_dense_format(z))


def _mix_2d(
    z: th.Tensor, fx: int, ax, fy: int, ay, adjoint: bool, out: th.Tensor, tmp: th.Tensor
) -> th.Tensor:
    """Both axes of the mix (x then y), or of its adjoint (y then x), through ``tmp`` into ``out``."""
    if adjoint:
        return _mix_axis_adjoint(_mix_axis_adjoint(z, fy, ay, -2, tmp), fx, ax, -1, out)
    return _mix_axis(_mix_axis(z, fx, ax, -1, tmp), fy, ay, -2, out)


def _shift_groups(shift: th.Tensor, dtype: th.dtype) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """``(order, floors, fracs)`` of per-sample shifts ``(B, 2)``: the batch permutation that makes samples
    sharing the integer parts of their shifts contiguous, then those parts and the fractions (in ``dtype``)."""
    floors = shift.floor()
    fracs = (shift - floors).to(dtype)
    floors = floors.long()
    offset = floors - floors.min(0).values  # >= 0, so a lexicographic key is easy
    key = offset[:, 0] * (int(offset[:, 1].max()) + 1) + offset[:, 1]
    order = th.argsort(key, stable=True)
    return order, floors[order], fracs[order]


def _grouped_mix(
    z: th.Tensor, order: th.Tensor, floors: th.Tensor, fracs: th.Tensor, adjoint: bool
) -> th.Tensor:
    """LIX with a shift per sample (or its adjoint): each group of samples sharing the integer parts of
    their shifts is mixed like one shared shift, with per-sample fractions. Costs two extra gathers of
    the map over the shared form."""
    grouped = th.index_select(z, 0, order, out=_scratch_like(z, "grouped"))
    mixed, tmp = _scratch_like(z, "mixed"), _scratch_like(z, "tmp")
    _, sizes = th.unique_consecutive(floors, dim=0, return_counts=True)
    start = 0
    for size in sizes.tolist():
        part = slice(start, start + size)
        fx, fy = floors[start].tolist()
        ax, ay = fracs[part, 0].view(-1, 1, 1, 1), fracs[part, 1].view(-1, 1, 1, 1)
        _mix_2d(grouped[part], fx, ax, fy, ay, adjoint, out=mixed[part], tmp=tmp[part])
        start += size
    return th.empty_like(z).index_copy_(0, order, mixed)


@th.library.custom_op("sb3_alix::lix_mix", mutates_args=())
def _lix_mix(z: th.Tensor, shift: th.Tensor, adjoint: bool) -> th.Tensor:
    """The CPU mix of :func:`lix_shift` (``adjoint``: its transpose, the backward). One op to autograd
    and to ``torch.compile``, which calls it as it is: its forms need the shift's integer parts on the
    host, and compiled or not they are the same kernels, so a compiled encoder mixes bitwise as eager."""
    height, width = z.shape[-2:]
    z = _dense(z)
    if shift.shape == (2,):
        dx, dy = (float(v) for v in shift.tolist())
        if abs(dx) < width - 1 and abs(dy) < height - 1:
            fx, fy = math.floor(dx), math.floor(dy)
            out, tmp = th.empty_like(z), _scratch_like(z, "tmp")
            return _mix_2d(z, fx, dx - fx, fy, dy - fy, adjoint, out=out, tmp=tmp)
        shift = shift.expand(z.shape[0], 2)  # shifts as large as the map: the general form
    # shifts in (at least) float32 whatever the map's dtype: bfloat16 would round the positions
    shift = shift.to(device=z.device, dtype=th.promote_types(z.dtype, th.float32))
    limit = th.tensor([width - 1, height - 1], device=z.device, dtype=shift.dtype)
    if bool((shift.abs() < limit).all()):
        return _grouped_mix(z, *_shift_groups(shift, z.dtype), adjoint=adjoint)
    a_y, a_x = _matrices(z, shift)
    if adjoint:
        a_y, a_x = a_y.transpose(-1, -2), a_x.transpose(-1, -2)
    return (a_y @ z @ a_x.transpose(-1, -2)).contiguous(memory_format=_dense_format(z))


@_lix_mix.register_fake
def _(z: th.Tensor, shift: th.Tensor, adjoint: bool) -> th.Tensor:
    return th.empty_like(z, memory_format=_dense_format(z))


def _save_shift(ctx, inputs: tuple, output: th.Tensor) -> None:
    ctx.save_for_backward(inputs[1])
    ctx.adjoint = inputs[2]


def _mix_backward(ctx, grad: th.Tensor):
    # the mix is linear in z: its backward is the adjoint mix of the same shift (nothing else saved)
    (shift,) = ctx.saved_tensors
    return _lix_mix(grad, shift, not ctx.adjoint), None, None


_lix_mix.register_autograd(_mix_backward, setup_context=_save_shift)


def lix_shift(z: th.Tensor, shift: th.Tensor) -> th.Tensor:
    """Apply LIX to ``z`` with an explicit shift (the paper's bilinear formula, section 4.2).

    ``out[b, c, i, j]`` is ``z[b, c]`` bilinearly interpolated at row ``i + dy`` and column
    ``j + dx``, reading a replicate-padded map (so borders never mix with zeros).

    The mix is separable. With one shift for the batch (the released code's choice) it runs as
    two ``lerp`` passes over offset views with a hand-written adjoint; with a shift per sample, the
    same per group of samples sharing the shifts' integer parts. Both are one custom op
    (``sb3_alix::lix_mix``). Shifts as large as the map fall back to ``A_y @ z @ A_x^T`` with the
    interpolation matrices of :func:`interpolation_matrices`; on CUDA every shift takes that form, which
    reads the shift on the device (no host synchronisation, so CUDA graphs can capture it). All forms
    are exact (tests compare them); ``benchmarks/bench_layers.py`` times them against ``grid_sample``.
    A bfloat16 or channels-last map is mixed in its own dtype and memory format, with positions in float32.

    :param z: feature map ``(B, C, H, W)``.
    :param shift: ``(2,)`` = ``(dx, dy)`` in pixels shared by the batch, or ``(B, 2)`` per sample.
    """
    if z.dim() != 4:
        raise ValueError(f"lix_shift expects a (B, C, H, W) map, got shape {tuple(z.shape)}")
    if shift.shape not in ((2,), (z.shape[0], 2)):
        raise ValueError(f"shift must have shape (2,) or ({z.shape[0]}, 2), got {tuple(shift.shape)}")
    if z.is_cuda or device_form_active():  # the matrix form reads the shift on the device: no host sync
        return _matrix_mix(z, shift)
    return _lix_mix(z, shift, False)


_DEVICE_FORM = [False]


def device_form_active() -> bool:
    """Whether :func:`device_form` is in effect."""
    return _DEVICE_FORM[0]


@contextlib.contextmanager
def device_form() -> Iterator[None]:
    """Inside the block, LIX mixes in CUDA's form (the interpolation matrices, shift read on the device)
    on every device: to test and count on a CPU what a CUDA update (and its compiled graph) runs."""
    previous, _DEVICE_FORM[0] = _DEVICE_FORM[0], True
    try:
        yield
    finally:
        _DEVICE_FORM[0] = previous


def _matrices(z: th.Tensor, shift: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """The :func:`interpolation_matrices` ``A_y``, ``A_x`` of ``shift`` (``(2,)`` or ``(B, 2)``) for ``z``,
    built in (at least) float32 and cast to ``z``'s dtype; ``(B, 1, n, n)`` for per-sample shifts."""
    height, width = z.shape[-2:]
    shift = shift.to(device=z.device, dtype=th.promote_types(z.dtype, th.float32))
    a_y = interpolation_matrices(height, shift[..., 1]).to(z.dtype)
    a_x = interpolation_matrices(width, shift[..., 0]).to(z.dtype)
    if shift.dim() == 2:
        a_y, a_x = a_y.unsqueeze(1), a_x.unsqueeze(1)  # (B, 1, H, H), (B, 1, W, W)
    return a_y, a_x


def _matrix_mix(z: th.Tensor, shift: th.Tensor) -> th.Tensor:
    """``A_y @ z @ A_x^T`` (:func:`_matrices`), differentiated by autograd."""
    a_y, a_x = _matrices(z, shift)
    return a_y @ z @ a_x.transpose(-1, -2)


def sample_shifts(
    batch_size: int, max_shift: th.Tensor | float, per_sample: bool, device: th.device | str = "cpu"
) -> th.Tensor:
    """Uniform shifts in ``[-max_shift, max_shift]``: ``(2,)`` per batch or ``(B, 2)`` per sample."""
    shape = (batch_size, 2) if per_sample else (2,)
    unit = th.rand(shape, device=device) * 2 - 1
    return unit * th.as_tensor(max_shift, device=device, dtype=unit.dtype)


def check_radius(name: str, radius: float) -> None:
    """A fixed LIX radius (``LIX``'s ``radius``, ``ALIXCnn``'s ``lix_shift``)."""
    check_number(name, radius, 0)


def check_pad(name: str, pad: int) -> None:
    """The pad of the image shifts (``RandomShift``'s ``pad``, ``ALIXCnn``'s ``shift_pad``)."""
    check_int(name, pad, 0)


class _TrainOnlyRegularizer(nn.Module):
    """Base of the layers that act only in training mode.

    ``override`` forces the layer on (``True``) or off (``False``) whatever the mode; ``None``
    follows ``self.training``. Set it with :func:`regularization`.
    """

    def __init__(self) -> None:
        super().__init__()
        self.override: bool | None = None

    @property
    def active(self) -> bool:
        return self.training if self.override is None else self.override


@contextlib.contextmanager
def regularization(module: nn.Module, enabled: bool | None) -> Iterator[None]:
    """Force every regularizer layer in ``module`` on or off (``None``: follow train/eval mode).

    Used for the TD target's next-observation encoding: the released A-LIX code encodes it with
    the layers active (train mode, under ``no_grad``).
    """
    layers = [m for m in module.modules() if isinstance(m, _TrainOnlyRegularizer)]
    previous = [m.override for m in layers]
    for m in layers:
        m.override = enabled
    try:
        yield
    finally:
        for m, p in zip(layers, previous, strict=True):
            m.override = p


class LIX(_TrainOnlyRegularizer):
    """Local signal mixing with a fixed shift radius in pixels (section 4.2).

    :param radius: shifts are uniform in ``[-radius, radius]`` pixels.
    :param per_sample: one shift per batch element instead of one per call (released code).
    """

    def __init__(self, radius: float = 1.25, per_sample: bool = False) -> None:
        super().__init__()
        check_radius("radius", radius)
        self.fixed_radius = float(radius)
        self.per_sample = per_sample

    def radius(self) -> th.Tensor | float:
        return self.fixed_radius

    def forward(self, z: th.Tensor) -> th.Tensor:
        if not self.active:
            return z
        shift = sample_shifts(z.shape[0], self.radius(), self.per_sample, z.device)
        return lix_shift(z, shift)

    def extra_repr(self) -> str:
        return f"per_sample={self.per_sample}"


# --------------------------------------------------------------------------------------------
# The normalised discontinuity score (section 3.3, eq. 2)
# --------------------------------------------------------------------------------------------
_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


def _neighbour_energies(grad_map: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """Means over the 8 neighbours ``g_n`` (3x3 window minus centre, replicate borders) of every
    position of ``grad_map`` ``(..., H, W)``: ``(noise = mean_n (g_n - g)^2, signal = mean_n g_n^2)``,
    accumulated one neighbour at a time (no stack of 8 shifted copies).
    """
    height, width = grad_map.shape[-2:]
    padded = F.pad(grad_map.reshape(-1, 1, height, width), (1, 1, 1, 1), mode="replicate")
    padded = padded.reshape(*grad_map.shape[:-2], height + 2, width + 2)
    noise, signal, diff = th.zeros_like(grad_map), th.zeros_like(grad_map), th.empty_like(grad_map)
    for dy, dx in _NEIGHBOURS:
        neighbour = padded[..., 1 + dy : 1 + dy + height, 1 + dx : 1 + dx + width]
        th.sub(neighbour, grad_map, out=diff)
        noise.addcmul_(diff, diff)
        signal.addcmul_(neighbour, neighbour)
    return noise.div_(len(_NEIGHBOURS)), signal.div_(len(_NEIGHBOURS))


_MEAN_CHUNK_ELEMENTS = 2**20


def _batch_mean_float64(grad: th.Tensor) -> th.Tensor:
    """``grad.double().mean(0)`` without a float64 copy of the whole map (on a CPU that copy costs
    more than the rest of ND): the batch is summed in float64 a chunk of about
    :data:`_MEAN_CHUNK_ELEMENTS` elements at a time. A float64 sum of float32 values is exact in any
    order unless their magnitudes span more than ~2^20, so the chunking practically never changes a
    bit.
    """
    batch = grad.shape[0]
    per_chunk = max(1, _MEAN_CHUNK_ELEMENTS // max(1, grad[0].numel()))
    total = None
    for chunk in grad.split(per_chunk):
        part = chunk.sum(0, dtype=th.float64)
        total = part if total is None else total.add_(part)
    return total / batch


def _batch_mean_float32(grad: th.Tensor) -> th.Tensor:
    """``grad.mean(0)``, accumulated and returned in float32 for a bfloat16 (or float16) gradient."""
    if grad.dtype in (th.float32, th.float64):
        return grad.mean(0)
    return grad.mean(0, dtype=th.float32)


def nd_score(
    grad: th.Tensor,
    form: str = "released",
    eps: float = 1e-20,
    batch_mean: bool = True,
    float64_mean: bool = True,
) -> th.Tensor:
    """Normalised discontinuity (ND) of a gradient (or feature) map ``(B, C, H, W)``.

    Both forms first average over the batch (``batch_mean``, as the released code does), then work
    in float64 on the small mean map (so that the squares of huge gradients cannot overflow), with
    the 8 neighbours of each position and replicate borders:
    ``noise = mean_n (g_n - g)^2`` (the paper's ``D``, eq. in section 3.3).

    * ``"released"`` -- the dual update's score: ``mean log(1 + noise / (mean_n g_n^2 + eps))``,
      i.e. eq. 2 with the squared centre replaced by the neighbours' energy, averaged (not summed)
      over positions; this is what the A-LIX code measures, target 0.535 / 0.635 / 0.75.
    * ``"paper"`` -- the analysis metric of section 3.3: ``mean noise / (g^2 + eps)``.

    :param float64_mean: accumulate the batch mean in float64 (``True``: exact for float32 input,
        for measurements; the ``"paper"`` form divides by small centres and shows float32 rounding)
        or in the map's own dtype (``False``: one fused pass, the released code's op; what
        :class:`NDProbe` uses on every update; a bfloat16 map is averaged in float32). A float32
        mean overflows, and ND is NaN, only for entries above ``3e38 / B``.
    :return: a float32 scalar tensor, finite for all-zero input and (``float64_mean``) every finite map.
    """
    if grad.dim() != 4:
        raise ValueError(f"nd_score expects a (B, C, H, W) map, got shape {tuple(grad.shape)}")
    grad = grad.detach()
    if not batch_mean:
        g = grad.double()
    else:
        g = _batch_mean_float64(grad) if float64_mean else _batch_mean_float32(grad).double()
    noise, signal = _neighbour_energies(g)
    if form == "released":
        return th.log1p(noise / (signal + eps)).mean().float()
    if form == "paper":
        return (noise / (g.pow(2) + eps)).mean().float()
    raise ValueError(f"unknown ND form {form!r}; valid: 'released', 'paper'")


# --------------------------------------------------------------------------------------------
# A-LIX: the adaptive radius and its dual update (section 4.3, eq. 3)
# --------------------------------------------------------------------------------------------
class AdaptiveShift(nn.Module):
    """The dual variable ``S`` (maximum shift, pixels) with its own Adam state, all buffers.

    Dual objective (eq. 3): ``min_S -S * (ND - target)``, gradient ``target - ND``: ``S`` rises
    while the gradient map is more discontinuous than the target and falls otherwise. After each
    step ``S`` is clamped to ``[min_shift, max_shift]``. A non-finite ND leaves everything as is.
    The step is Adam's exactly (``torch.optim.Adam`` on the same gradients gives the same ``S``).
    """

    def __init__(
        self,
        initial_shift: float = 1.25,
        nd_target: float = 0.535,
        lr: float = 5e-3,
        betas: tuple[float, float] = (0.5, 0.999),
        eps: float = 1e-8,
        min_shift: float = 0.0,
        max_shift: float = 2.5,
    ) -> None:
        self.check_options(initial_shift, nd_target, lr, betas, eps, min_shift, max_shift)
        super().__init__()
        self.nd_target, self.lr, self.betas, self.eps = float(nd_target), float(lr), tuple(betas), float(eps)
        self.min_shift, self.max_shift = float(min_shift), float(max_shift)
        self.register_buffer("S", th.tensor(float(initial_shift)))
        self.register_buffer("adam_m", th.tensor(0.0))
        self.register_buffer("adam_v", th.tensor(0.0))
        self.register_buffer("adam_steps", th.tensor(0, dtype=th.long))
        self._step = self._adam_step

    @staticmethod
    def check_options(
        initial_shift: float,
        nd_target: float,
        lr: float,
        betas: tuple[float, float],
        eps: float,
        min_shift: float,
        max_shift: float,
    ) -> None:
        """The constructor's checks (before anything is built)."""
        check_number("max_shift", max_shift, 0)
        require(
            is_number(min_shift) and 0 <= min_shift <= max_shift,
            "min_shift",
            min_shift,
            f"a number in [0, max_shift = {max_shift}] (pixels)",
        )
        require(
            is_number(initial_shift) and min_shift <= initial_shift <= max_shift,
            "initial_shift",
            initial_shift,
            f"a number in [min_shift, max_shift] = [{min_shift}, {max_shift}] (pixels)",
        )
        check_number("nd_target", nd_target, 0)
        check_number("lr", lr, above=0)
        require(
            isinstance(betas, tuple | list)
            and len(betas) == 2
            and all(is_number(b) and 0 <= b < 1 for b in betas),
            "betas",
            betas,
            "a pair of numbers in [0, 1)",
        )
        check_number("eps", eps, above=0)

    def compile_step(self, **compile_kwargs) -> None:
        """Take :meth:`dual_step` with ``torch.compile(**compile_kwargs)`` of the same step."""
        self._step = th.compile(self._adam_step, **compile_kwargs)

    @th.no_grad()
    def dual_step(self, nd: th.Tensor) -> None:
        """One Adam step on eq. 3 given a measured ND (no host sync)."""
        self._step(nd)

    def _adam_step(self, nd: th.Tensor) -> None:
        finite = th.isfinite(nd)
        grad = th.where(finite, self.nd_target - nd, th.zeros_like(nd)).to(self.S.dtype)
        beta1, beta2 = self.betas
        steps = self.adam_steps + finite.long()
        m = th.where(finite, beta1 * self.adam_m + (1 - beta1) * grad, self.adam_m)
        v = th.where(finite, beta2 * self.adam_v + (1 - beta2) * grad * grad, self.adam_v)
        t = steps.clamp(min=1).to(self.S.dtype)
        denom = (v / (1 - beta2**t)).sqrt() + self.eps
        update = self.lr * (m / (1 - beta1**t)) / denom
        new_s = (self.S - th.where(finite, update, th.zeros_like(update))).clamp(
            self.min_shift, self.max_shift
        )
        self.S.copy_(new_s)
        self.adam_m.copy_(m)
        self.adam_v.copy_(v)
        self.adam_steps.copy_(steps)

    def extra_repr(self) -> str:
        return (
            f"S={self.S.item():.4f}px, nd_target={self.nd_target}, lr={self.lr}, betas={self.betas}, "
            f"bounds=[{self.min_shift}, {self.max_shift}]"
        )


class _MeasureND(th.autograd.Function):
    """Identity whose backward hands the incoming gradient to an :class:`NDProbe`."""

    @staticmethod
    def forward(ctx, z: th.Tensor, probe: NDProbe) -> th.Tensor:  # type: ignore[override]
        ctx.probe = probe
        return z.view_as(z)

    @staticmethod
    def backward(ctx, grad: th.Tensor):  # type: ignore[override]
        ctx.probe.observe(grad)
        return grad, None


def _probe_score(grad: th.Tensor) -> th.Tensor:
    """The probe's ND: one pass over the gradient for the batch mean, as the released code."""
    return nd_score(grad, float64_mean=False)


class NDProbe(nn.Module):
    """Measures ND of the gradient flowing back through it (training mode, gradients flowing).

    Which backward passes are measured: the one an owner of ``train()`` announces with
    :meth:`measure_next` (our agents: every update that steps ``S`` or logs ND); otherwise every
    ``log_every``-th pass (those whose index in :attr:`backward_passes` is a multiple of it), or every
    pass when the probe steps ``shift`` itself. The measured values accumulate until :meth:`pop_mean_nd`
    reads them (for logging); :attr:`last_nd` is the latest, handed once to a dual step by :meth:`take_last_nd`.

    :param shift: the ``S`` to step inside the backward after each measurement: only for an encoder
        dropped into a stock SB3 algorithm, whose ``train()`` cannot call the step (``None``: measure only).
    :param log_every: without a ``shift`` and an announcement, measure every ``log_every``-th pass (1: all).
    """

    def __init__(self, shift: AdaptiveShift | None = None, log_every: int = 1) -> None:
        super().__init__()
        check_int("log_every", log_every, 1)
        # not a submodule: the owner of ``shift`` registers it once (see ALIX)
        object.__setattr__(self, "shift", shift)
        self.log_every = log_every
        self.backward_passes = 0
        self.steps_paused = False
        self.last_nd: th.Tensor | None = None
        self._last_nd_taken = True
        self._measure_next: bool | None = None
        self._nd_sum: th.Tensor | None = None
        self._nd_count = 0
        self._score = _probe_score

    def compile_score(self, **compile_kwargs) -> None:
        """Measure ND with ``torch.compile(**compile_kwargs)`` of the same score (one fused kernel
        or a few instead of ~50 dispatched ops)."""
        self._score = th.compile(_probe_score, **compile_kwargs)

    def forward(self, z: th.Tensor) -> th.Tensor:
        if self.training and z.requires_grad:
            return _MeasureND.apply(z, self)
        return z

    def measure_next(self, measure: bool) -> None:
        """Whether the next backward pass is measured (then the pass count rule resumes)."""
        self._measure_next = bool(measure)

    def observe(self, grad: th.Tensor) -> None:
        measure, self._measure_next = self._measure_next, None
        if measure is None:
            measure = self.shift is not None or self.backward_passes % self.log_every == 0
        self.backward_passes += 1
        if not measure:
            return
        nd = self._score(grad)
        self.last_nd, self._last_nd_taken = nd, False
        self._nd_sum = nd if self._nd_sum is None else self._nd_sum + nd
        self._nd_count += 1
        if self.shift is not None and not self.steps_paused:
            self.shift.dual_step(nd)

    def take_last_nd(self) -> th.Tensor | None:
        """The ND of the latest measured pass, once (``None`` if no pass was measured since the last call)."""
        if self._last_nd_taken:
            return None
        self._last_nd_taken = True
        return self.last_nd

    def pop_mean_nd(self) -> th.Tensor | None:
        """Mean ND since the last call, a 0-d float32 tensor on the gradient's device (``None`` if no
        backward happened), then reset. Reading it costs no host synchronisation."""
        if self._nd_count == 0:
            return None
        mean = self._nd_sum / self._nd_count
        self._nd_sum, self._nd_count = None, 0
        return mean


class ALIX(LIX):
    """LIX whose radius is the shared, adaptive :class:`AdaptiveShift` ``S`` (section 4.3)."""

    def __init__(self, shift: AdaptiveShift, per_sample: bool = False) -> None:
        super().__init__(radius=0.0, per_sample=per_sample)
        # a plain attribute, not a submodule: several layers share one S, registered once
        # by the owner (the encoder) so that it appears exactly once in the state_dict
        object.__setattr__(self, "shift", shift)

    def radius(self) -> th.Tensor:
        return self.shift.S


# --------------------------------------------------------------------------------------------
# DrQ-v2 baselines: image-level random shifts
# --------------------------------------------------------------------------------------------
class RandomShift(_TrainOnlyRegularizer):
    """DrQ-v2 augmentation: replicate-pad by ``pad`` and crop back at a random integer offset,
    independently per sample (equivalently, an integer translation in ``[-pad, pad]``).
    """

    def __init__(self, pad: int = 4) -> None:
        super().__init__()
        check_pad("pad", pad)
        self.pad = int(pad)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if not self.active or self.pad == 0:
            return x
        batch, _, height, width = x.shape
        padded = F.pad(x, (self.pad,) * 4, mode="replicate")
        offsets = th.randint(0, 2 * self.pad + 1, (batch, 2), device=x.device)
        rows = (th.arange(height, device=x.device) + offsets[:, :1]).view(batch, 1, height, 1)
        cols = (th.arange(width, device=x.device) + offsets[:, 1:]).view(batch, 1, 1, width)
        batch_idx = th.arange(batch, device=x.device).view(batch, 1, 1, 1)
        channel_idx = th.arange(x.shape[1], device=x.device).view(1, -1, 1, 1)
        return padded[batch_idx, channel_idx, rows, cols]

    def extra_repr(self) -> str:
        return f"pad={self.pad}"


class AdaptiveRandomShift(_TrainOnlyRegularizer):
    """Random shifts of the image whose radius is an :class:`AdaptiveShift` (continuous,
    per-sample, bilinear, replicate borders), tuned by ND of the final feature gradient.
    """

    def __init__(self, shift: AdaptiveShift) -> None:
        super().__init__()
        object.__setattr__(self, "shift", shift)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if not self.active:
            return x
        return lix_shift(x, sample_shifts(x.shape[0], self.shift.S, per_sample=True, device=x.device))
