"""The restructured code gives the recorded seeded values bitwise (CPU, one torch thread), against the
values recorded on a CPU of the same kernel family (``record.capability()``).

``tests/golden/golden.json`` was written by ``tests/golden/record.py`` from the code before the
restructuring; a case whose defaults were changed on purpose since passes the switches that restore
the recorded behaviour (see ``CASES`` there).
"""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "golden"))
import record  # noqa: E402

GOLDEN = record.load().get(record.capability())
pytestmark = [
    pytest.mark.usefixtures("one_torch_thread"),  # tests/conftest.py
    pytest.mark.skipif(
        GOLDEN is None,
        reason=f"no golden values recorded on a {record.capability()} CPU (record them from unchanged code)",
    ),
]


def same(result: dict, golden: dict) -> bool:
    """Equal as JSON text: every float to its last bit, and ``nan`` equal to ``nan``."""
    return json.dumps(result, sort_keys=True) == json.dumps(golden, sort_keys=True)


@pytest.mark.parametrize("name", sorted(record.CASES))
def test_agent_golden_values(name):
    assert same(record.run_case(name), GOLDEN[name])


def test_diagnostics_golden_values():
    assert same(record.diagnostics_case(), GOLDEN["diagnostics_td3_alix"])
