"""The one progress bar (tqdm on stderr) of collect, indexing and training; None when switched off."""
from __future__ import annotations

import sys


def progress_bar(total: int, enabled: bool, *, unit: str, desc: str | None = None, initial: int = 0):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, file=sys.stderr, unit=unit, desc=desc, dynamic_ncols=True,
                smoothing=0.05)
