"""The opt-in ``compile`` switch of our agents: their networks under ``torch.compile`` (inductor).

What is compiled (``ALIXPolicy.compile_networks``), each as one graph without breaks (``fullgraph=True``):
the heads (TD3ALIX: actor, critic, critic target; DQNALIX: both Q heads); each encoder's conv stack
up to the ND probe (convs, ReLUs, the regulariser; on a CPU only a stack that does not mix); ND and
the dual step of ``S``. The probe's backward stays eager, measuring ND and handing it to the agent's
explicit dual step. Adam steps fused. The losses, the TD target's arithmetic, the replay and the
logging run eagerly as without the switch.

* On a CPU inductor writes fused C++ (it needs a C++ compiler). The LIX mixing there is the custom
  op ``sb3_alix::lix_mix``, which needs the shift on the host; inductor would convert the map's layout
  around it, which measured slower than eager, so a mixing stack stays eager on a CPU.
* On CUDA it writes Triton kernels, and the compiled parts replay captured CUDA graphs (inductor's
  ``triton.cudagraphs``, what ``mode="reduce-overhead"`` sets); there the mixing is the matrix form,
  which reads the shift on the device.
* ND and the dual step of ``S`` are compiled too, without CUDA graphs (their results outlive a call).
* Random draws (the shifts, the target noise) come from torch's own generator (``fallback_random``),
  so a seeded compiled run draws what the eager one draws.

Shapes are static: a network compiles once per input shape and mode it meets (acting on one
observation, updates on a batch, the TD target, evaluation), the first call of each taking seconds to
a minute. Several compiled agents in one process share each network's function, and so dynamo's limit
of graphs per function (8 by default): :func:`allow_recompiles` raises it, once, to
:data:`RECOMPILE_LIMIT`.
"""

from __future__ import annotations

import sys
from typing import Any

import torch as th

from sb3_alix.checks import BadArgument

__all__ = ["RECOMPILE_LIMIT", "allow_recompiles", "check_compile", "inductor_options"]

RECOMPILE_LIMIT = 64


def allow_recompiles() -> None:
    """Raise dynamo's per-function graph limit to at least :data:`RECOMPILE_LIMIT` (a process-wide
    setting of torch): with ``fullgraph=True`` a function past the limit is an error, not eager code."""
    th._dynamo.config.recompile_limit = max(th._dynamo.config.recompile_limit, RECOMPILE_LIMIT)


def inductor_options(device: th.device, cuda_graphs: bool = True) -> dict[str, Any]:
    """The inductor options of an agent's compiled networks on ``device``; ``cuda_graphs=False`` for
    functions whose outputs outlive the next call (ND is accumulated across updates for the log, and
    a replayed CUDA graph would overwrite it)."""
    options: dict[str, Any] = {"fallback_random": True}
    if device.type == "cuda" and cuda_graphs:
        options["triton.cudagraphs"] = True
    return options


def check_compile(device: th.device, name: str = "compile") -> None:
    """Refuse the switch ``name`` (a :class:`~sb3_alix.checks.BadArgument`) where inductor cannot
    compile for ``device``: an unsupported Python, no C++ compiler (CPU), no Triton (CUDA) or another
    device type."""
    prefix = "False here: torch.compile"
    if not th._dynamo.is_dynamo_supported():
        raise BadArgument(
            name,
            True,
            f"{prefix} does not support Python {sys.version.split()[0]} in torch {th.__version__}",
        )
    if device.type == "cpu":
        from torch._inductor.cpp_builder import get_cpp_compiler

        try:
            get_cpp_compiler()
        except Exception as error:  # inductor's InvalidCxxCompiler, or an OS error running it
            message = str(error).strip()
            reason = message.splitlines()[0] if message else type(error).__name__
            raise BadArgument(
                name,
                True,
                f"{prefix} needs a C++ compiler on the CPU and found none ({reason}); install g++ "
                "(or point CXX at one)",
            ) from None
    elif device.type == "cuda":
        from torch.utils._triton import has_triton

        if not has_triton():
            raise BadArgument(
                name,
                True,
                f"{prefix} needs Triton on CUDA and this torch has none (pip install triton, matching "
                f"torch {th.__version__})",
            )
    else:
        raise BadArgument(name, True, f"{prefix} runs on 'cpu' or 'cuda' devices, not {device.type!r}")
