"""Record a video of a trained agent: rl-zoo3's own ``record_video`` command, with this package's keys and env ids.

    python -m sb3_alix.runs.record_video --algo td3_alix --env dmc-cheetah-run [-f logs] [--exp-id N] [-n STEPS]
        [--load-best | --load-checkpoint STEPS | --load-last-checkpoint] [-o FOLDER] [--stochastic] ...

Every option is rl-zoo3's (``--help`` lists them), with the defaults, loading and errors of
:mod:`sb3_alix.runs.enjoy`. The video is an mp4 of ``-n`` steps (``n >= 1``; ``n + 1`` frames: the reset
frame, then one per step) made from the env's ``rgb_array`` renders (for ``dmc-*``: the newest frame the
agent sees, at the env's ``render_fps``) by SB3's ``VecVideoRecorder``, every frame written by MoviePy's
ffmpeg writer (:class:`EveryFrameRecorder`), to ``-o`` (default: ``<run folder>/videos``) as
``final-model-<algo>-<env>-step-0-to-step-<n>.mp4`` (``best-model-...``, ``checkpoint-<steps>-...`` with
``--load-best``, ``--load-checkpoint``). No display is needed.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from stable_baselines3.common import vec_env
from stable_baselines3.common.vec_env import VecVideoRecorder

from sb3_alix.commands import run_command
from sb3_alix.runs.enjoy import zoo_main

PROG = "sb3_alix.runs.record_video"


class EveryFrameRecorder(VecVideoRecorder):
    """SB3's ``VecVideoRecorder`` writing each frame it recorded. SB3's own hands them to a MoviePy clip,
    which writes ``int(duration * fps)`` frames of a duration summed from ``1 / fps`` per frame: one
    short where the sum rounds down (500 of 501 frames at 50 frames/s, 7 of 8 at 10)."""

    def _stop_recording(self) -> None:
        from moviepy.video.io.ffmpeg_writer import FFMPEG_VideoWriter

        if self.recorded_frames:
            height, width = self.recorded_frames[0].shape[:2]
            with FFMPEG_VideoWriter(self.video_path, (width, height), self.frames_per_sec) as writer:
                for frame in self.recorded_frames:
                    writer.write_frame(frame)
        self.recorded_frames, self.recording = [], False


def record(argv: list[str]) -> None:
    """rl-zoo3's ``record_video`` on ``argv`` with :class:`EveryFrameRecorder` (its script imports the
    recorder from ``stable_baselines3.common.vec_env`` when it runs)."""
    vec_env.VecVideoRecorder = EveryFrameRecorder
    try:
        zoo_main("record_video", PROG)(argv)
    finally:
        vec_env.VecVideoRecorder = VecVideoRecorder


def main(argv: Sequence[str] | None = None) -> int:
    """The command (``python -m sb3_alix.runs.record_video``, ``sb3-alix-record-video``); returns its exit status."""
    return run_command(PROG, record, argv)


if __name__ == "__main__":
    sys.exit(main())
