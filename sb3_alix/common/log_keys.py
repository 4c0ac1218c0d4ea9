"""The A-LIX scalars' log keys, one table for training (TensorBoard) and the offline experiment.

``S`` is the shift radius in pixels, ``nd`` the mean ND of the final feature map's gradient since the
last record (paper section 3.3, eq. 2). The critic's encoder logs under ``alix/``; another encoder
under ``alix/<module path>/`` (e.g. ``alix/actor/S`` for SAC's actor extractor).
"""

from __future__ import annotations

ALIX_PREFIX = "alix"
SHIFT = "S"
ND = "nd"


def alix_key(scalar: str, prefix: str = ALIX_PREFIX) -> str:
    """``<prefix>/<scalar>``, e.g. ``alix/S``; ``scalar`` is :data:`SHIFT` or :data:`ND`."""
    if scalar not in (SHIFT, ND):
        raise ValueError(f"scalar = {scalar!r}: must be {SHIFT!r} or {ND!r}")
    return f"{prefix}/{scalar}"


#: Column names of results files written before this table, and the key each now reads as.
LEGACY_KEYS = {"alix_S": alix_key(SHIFT), "nd_train": alix_key(ND)}
