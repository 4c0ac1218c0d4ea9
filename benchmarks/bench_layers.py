"""Forward+backward cost of the DrQ-v2 encoder with each regulariser, of ND and of the Q heads.

    python benchmarks/bench_layers.py [--batch 256] [--repeats 5] [--part encoder nd critic] [--device cpu]
                                     [--no-retain]

Prints ms per call and the ratio to a baseline row, one table per part; variants are interleaved
round-robin so machine noise hits all of them alike.

* ``encoder``: the conv stack (batch 256, 9x84x84 input) with each regulariser. Targets:
  per-batch A-LIX <= 1.15x plain (<= 1.3x before the fast-path work), per-sample <= 1.5x, both faster than the ``grid_sample`` form of
  the same mixing (the authors' implementation style).
* ``nd``: ND of a ``(256, 32, 35, 35)`` gradient in the released code's style (float32 batch mean,
  3x3 patches by a convolution with one-hot kernels, float32 maths), as :class:`~sb3_alix.layers.NDProbe`
  measures it (float32 batch mean), as :func:`~sb3_alix.layers.nd_score` does by default (float64
  batch mean, chunk by chunk) and as both did before (a float64 copy of the whole gradient).
* ``critic``: forward+backward of the twin Q heads 1024-1024 on 50 + 6 inputs (the critic with a
  50-feature trunk), as two ``nn.Linear`` stacks and as one batched ensemble
  (:class:`~sb3_alix.td3_alix.policies.EnsembleLinear`).
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np
import torch as th
import torch.nn.functional as F
from timing import allocator_setting, machine, print_ratio_table, synced

from sb3_alix.extractors import ALIXCnn
from sb3_alix.layers import LIX, nd_score, sample_shifts
from sb3_alix.td3_alix.policies import DrQCritic


class GridSampleLIX(LIX):
    """The same per-batch mixing through replicate padding + ``F.grid_sample`` (for comparison)."""

    def forward(self, z: th.Tensor) -> th.Tensor:
        if not self.active:
            return z
        batch, _, height, width = z.shape
        pad = math.ceil(self.fixed_radius) + 1
        padded = F.pad(z, (pad,) * 4, mode="replicate")
        dx, dy = sample_shifts(batch, self.fixed_radius, per_sample=False, device=z.device)
        xs = th.arange(width, dtype=z.dtype, device=z.device) + pad + dx
        ys = th.arange(height, dtype=z.dtype, device=z.device) + pad + dy
        # align_corners=True: normalised -1 / +1 are the centres of the first / last padded pixel
        gx = xs / (width + 2 * pad - 1) * 2 - 1
        gy = ys / (height + 2 * pad - 1) * 2 - 1
        grid = th.stack(th.meshgrid(gy, gx, indexing="ij")[::-1], dim=-1)
        return F.grid_sample(padded, grid.expand(batch, -1, -1, -1), align_corners=True)


def encoder_variants() -> dict[str, th.nn.Module]:
    space = gym.spaces.Box(0, 255, (9, 84, 84), np.uint8)
    grid = ALIXCnn(space, regularizer="lix", projection=False)
    for i, m in enumerate(grid.convs):
        if isinstance(m, LIX):
            grid.convs[i] = GridSampleLIX(m.fixed_radius)
    return {
        "plain (no regulariser)": ALIXCnn(space, regularizer="none", projection=False),
        "A-LIX per batch (default)": ALIXCnn(space, regularizer="alix", projection=False),
        "LIX per batch": ALIXCnn(space, regularizer="lix", projection=False),
        "LIX per sample": ALIXCnn(space, regularizer="lix", per_sample=True, projection=False),
        "LIX per batch, grid_sample": grid,
        "random shift aug (DrQ-v2)": ALIXCnn(space, regularizer="shift", projection=False),
    }


def released_style_nd(grad: th.Tensor, eps: float = 1e-20) -> th.Tensor:
    """The released code's ND, written out: float32 batch mean, replicate-padded 3x3 patches by a
    convolution with one-hot kernels, ``mean log(1 + noise / (signal + eps))`` over the 8 neighbours."""
    mean = grad.mean(0, keepdim=True)
    padded = F.pad(mean, (1, 1, 1, 1), mode="replicate")
    one_hot = th.eye(9, device=grad.device, dtype=grad.dtype).view(9, 1, 3, 3)
    patches = F.conv2d(padded.flatten(0, 1).unsqueeze(1), one_hot).view(1, grad.shape[1], 9, *grad.shape[2:])
    signal = (patches.pow(2).sum(2) - mean.pow(2)) / 8
    noise = (patches - mean.unsqueeze(2)).pow(2).sum(2) / 8
    return th.log1p(noise / (signal + eps)).mean()


def measure(device: str, calls: dict, repeats: int) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {name: [] for name in calls}
    for fn, *args in calls.values():  # warm-up
        synced(device, fn, *args)
    for _ in range(repeats):
        for name, (fn, *args) in calls.items():
            times[name].append(synced(device, fn, *args))
    return times


def encoder_table(batch: int, repeats: int, device: str) -> None:
    obs = th.rand(batch, 9, 84, 84, device=device)
    calls = {
        name: (lambda e: e(obs).pow(2).mean().backward(), enc.to(device))
        for name, enc in encoder_variants().items()
    }
    title = f"DrQ-v2 encoder forward+backward, batch {batch}"
    print_ratio_table(
        title, measure(device, calls, repeats), baseline="plain (no regulariser)", label="variant"
    )


def nd_table(batch: int, repeats: int, device: str) -> None:
    grad = th.randn(batch, 32, 35, 35, device=device)
    calls = {
        "released style (float32)": (released_style_nd, grad),
        "NDProbe's (float32 mean)": (lambda g: nd_score(g, float64_mean=False), grad),
        "nd_score (float64 mean)": (nd_score, grad),
        "before (float64 copy, mean)": (lambda g: nd_score(g.double()), grad),
    }
    for name, (fn, arg) in calls.items():
        print(f"{name:<30}ND {fn(arg).item():.7f}")
    title = f"ND of a ({batch}, 32, 35, 35) gradient"
    print_ratio_table(
        title, measure(device, calls, repeats), baseline="released style (float32)", label="variant"
    )


def critic_table(batch: int, repeats: int, device: str) -> None:
    # a 50-feature input, so that the trunk (the same in both) costs next to nothing
    features, actions = th.randn(batch, 50, device=device), th.rand(batch, 6, device=device) * 2 - 1
    calls = {}
    for layout in ("separate", "ensemble"):
        critic = DrQCritic(50, 6, 50, 1024, layout).to(device)
        critic.init_weights(1.0)
        calls[f"{layout} Q heads"] = (lambda c: sum(q.sum() for q in c(features, actions)).backward(), critic)
    title = f"twin Q heads 1024-1024 on 50 + 6 inputs, forward+backward, batch {batch}"
    print_ratio_table(title, measure(device, calls, repeats), baseline="separate Q heads", label="variant")


PARTS = {"encoder": encoder_table, "nd": nd_table, "critic": critic_table}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--part", nargs="+", choices=sorted(PARTS), default=list(PARTS))
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--no-retain", action="store_true", help="keep glibc's default allocator setting")
    args = parser.parse_args()
    allocator = allocator_setting(retain=not args.no_retain)
    th.manual_seed(0)
    print(f"{machine(args.device)}; {allocator}")
    for part in args.part:
        PARTS[part](args.batch, args.repeats, args.device)
        print()


if __name__ == "__main__":
    main()
