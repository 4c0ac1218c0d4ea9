"""Record a video of a trained agent: rl-zoo3's own ``record_video`` command, with this package's keys and env ids.

    python -m sb3_alix.runs.record_video --algo td3_alix --env dmc-cheetah-run [-f logs] [--exp-id N] [-n STEPS]
        [--load-best | --load-checkpoint STEPS | --load-last-checkpoint] [-o FOLDER] [--stochastic] ...

Every option is rl-zoo3's (``--help`` lists them), with the defaults, loading and errors of
:mod:`sb3_alix.runs.enjoy`. The video is an mp4 of ``-n`` steps (``n + 1`` frames: the reset frame, then
one per step) made from the env's ``rgb_array`` renders (for ``dmc-*``: the newest frame the agent sees,
at the env's ``render_fps``) by SB3's ``VecVideoRecorder`` (MoviePy), written to ``-o`` (default:
``<run folder>/videos``) as ``final-model-<algo>-<env>-step-0-to-step-<n>.mp4`` (``best-model-...``,
``checkpoint-<steps>-...`` with ``--load-best``, ``--load-checkpoint``). No display is needed.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from sb3_alix.commands import run_command
from sb3_alix.runs.enjoy import zoo_main

PROG = "sb3_alix.runs.record_video"


def main(argv: Sequence[str] | None = None) -> int:
    """The command (``python -m sb3_alix.runs.record_video``, ``sb3-alix-record-video``); returns its exit status."""
    return run_command(PROG, zoo_main("record_video", PROG), argv)


if __name__ == "__main__":
    sys.exit(main())
