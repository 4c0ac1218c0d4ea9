"""Our ExperimentManager for a training command line, built by rl-zoo3's ``train()`` as in a real run and
handed back before it sets anything up (no run folder, env or model)."""

from __future__ import annotations

from sb3_alix.runs.experiment import ResumableExperimentManager, TrainRun
from sb3_alix.runs.train import PROG, _split
from sb3_alix.runs.zoo import run_zoo_command


class _Built(Exception):  # noqa: N818
    def __init__(self, manager: ResumableExperimentManager) -> None:
        super().__init__("built")
        self.manager = manager


def manager_of(argv: list[str]) -> ResumableExperimentManager:
    options, zoo_argv = _split(argv)
    run = TrainRun(options, argv)

    def build(*args, **kwargs):
        raise _Built(ResumableExperimentManager(run, *args, **kwargs))

    try:
        run_zoo_command("train", zoo_argv, PROG, build)
    except _Built as built:
        return built.manager
    raise AssertionError("rl-zoo3's train() built no manager")
