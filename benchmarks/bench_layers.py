"""Forward+backward cost of the DrQ-v2 encoder with each regulariser, measured side by side.

    python benchmarks/bench_layers.py [--batch 256] [--repeats 5]

Prints ms per forward+backward (conv stack only, batch 256, 9x84x84 input) and the ratio to the
plain encoder. Variants are interleaved round-robin so machine noise hits all of them alike.
Targets (issue 2): per-batch A-LIX <= 1.3x plain, per-sample <= 1.5x, both faster than the
``grid_sample`` form of the same mixing (the authors' implementation style).
"""

from __future__ import annotations

import argparse
import math
import time

import gymnasium as gym
import numpy as np
import torch as th
import torch.nn.functional as F
from timing import print_ratio_table

from sb3_alix.extractors import ALIXCnn
from sb3_alix.layers import LIX, sample_shifts


class GridSampleLIX(LIX):
    """The same per-batch mixing through replicate padding + ``F.grid_sample`` (for comparison)."""

    def forward(self, z: th.Tensor) -> th.Tensor:
        if not self.active:
            return z
        batch, _, height, width = z.shape
        pad = math.ceil(self.max_shift) + 1
        padded = F.pad(z, (pad,) * 4, mode="replicate")
        dx, dy = sample_shifts(batch, self.max_shift, per_sample=False, device=z.device)
        xs = th.arange(width, dtype=z.dtype) + pad + dx
        ys = th.arange(height, dtype=z.dtype) + pad + dy
        # align_corners=True: normalised -1 / +1 are the centres of the first / last padded pixel
        gx = xs / (width + 2 * pad - 1) * 2 - 1
        gy = ys / (height + 2 * pad - 1) * 2 - 1
        grid = th.stack(th.meshgrid(gy, gx, indexing="ij")[::-1], dim=-1)
        return F.grid_sample(padded, grid.expand(batch, -1, -1, -1), align_corners=True)


def variants() -> dict[str, th.nn.Module]:
    space = gym.spaces.Box(0, 255, (9, 84, 84), np.uint8)
    grid = ALIXCnn(space, regularizer="lix", projection=False)
    for i, m in enumerate(grid.convs):
        if isinstance(m, LIX):
            grid.convs[i] = GridSampleLIX(m.max_shift)
    return {
        "plain (no regulariser)": ALIXCnn(space, regularizer="none", projection=False),
        "A-LIX per batch (default)": ALIXCnn(space, regularizer="alix", projection=False),
        "LIX per batch": ALIXCnn(space, regularizer="lix", projection=False),
        "LIX per sample": ALIXCnn(space, regularizer="lix", per_sample=True, projection=False),
        "LIX per batch, grid_sample": grid,
        "random shift aug (DrQ-v2)": ALIXCnn(space, regularizer="shift", projection=False),
    }


def step(encoder: th.nn.Module, obs: th.Tensor) -> float:
    start = time.perf_counter()
    encoder(obs).pow(2).mean().backward()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    th.manual_seed(0)
    encoders = variants()
    obs = th.rand(args.batch, 9, 84, 84)
    times: dict[str, list[float]] = {name: [] for name in encoders}
    for enc in encoders.values():  # warm-up
        step(enc, obs)
    for _ in range(args.repeats):
        for name, enc in encoders.items():
            times[name].append(step(enc, obs))
    title = f"DrQ-v2 encoder forward+backward, batch {args.batch}, torch {th.__version__}, {th.get_num_threads()} threads"
    print_ratio_table(title, times, baseline="plain (no regulariser)", label="variant")


if __name__ == "__main__":
    main()
