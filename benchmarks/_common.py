"""Shared by the benchmark scripts: where results go and how the last line is printed."""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT))


def emit(name: str, figures: dict) -> None:
    """Write benchmarks/results/NAME.json and print the figures as the last line of output."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(figures, indent=2) + "\n")
    print(json.dumps(figures))


def machine_probe() -> float:
    """Seconds one core takes for a fixed mix of plain-Python and small-numpy work that has nothing to do
    with parkpilot's code (the best of three tries). This machine's speed drifts by up to 1.7x over
    minutes to days: a speed figure is comparable with another only where their probes are alike (larger
    = a slower machine)."""
    import time

    import numpy as np
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        s = 0
        for i in range(2_000_000):
            s += i * i
        a = np.arange(64.0)
        for _ in range(40_000):
            a = np.sqrt(a * a + 1.0) - 0.5
        best = min(best, time.perf_counter() - t)
    return round(best, 3)
