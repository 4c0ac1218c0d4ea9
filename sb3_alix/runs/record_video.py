"""Record a video of a trained agent: rl-zoo3's ``record_video`` for this package's keys and env ids.

    python -m sb3_alix.runs.record_video --algo td3_alix --env dmc-cheetah-run -f logs [--exp-id N] [-n STEPS]
        [--load-best | --load-checkpoint STEPS | --load-last-checkpoint] [-o FOLDER] [--stochastic] ...

Every option of ``python -m rl_zoo3.record_video`` works (``--help`` lists them), with the differences
of :mod:`sb3_alix.runs.enjoy`. The video is an mp4 of ``-n`` steps (``n + 1`` frames: the reset frame, then one
per step) made from the env's ``rgb_array`` renders (for ``dmc-*``: the newest frame the agent sees, at
the env's ``render_fps``) by SB3's ``VecVideoRecorder`` (MoviePy), written to ``-o`` (default:
``<run folder>/videos``) as ``final-model-<algo>-<env>-step-0-to-step-<n>.mp4`` (``best-model-...``,
``checkpoint-<steps>-...`` with ``--load-best``, ``--load-checkpoint``). No display is needed.
"""

from __future__ import annotations

import sys

from sb3_alix.runs.enjoy import command_line, run_zoo_script


def main(argv: list[str] | None = None) -> None:
    run_zoo_script(
        "rl_zoo3.record_video", list(sys.argv[1:] if argv is None else argv), "sb3_alix.runs.record_video"
    )


if __name__ == "__main__":
    command_line(main, "sb3_alix.runs.record_video")
