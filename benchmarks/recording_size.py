"""Size and speed of a recording: a simulated 60 s episode (100 Hz ticks: IMU, wheel speed, steering,
pedals, EKF state with 8x8 covariance, 2 driver commands + final, mode, ground truth; gear and GNSS at
10 Hz, ultrasonic at 20 Hz, 4 cameras 160x120 at 10 Hz). Budget: <= 20 MB per minute.
Prints a table, then one JSON line (the last line) with the figures."""
from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from parkpilot.recording import EpisodeReader, EpisodeWriter, inspect_file
from parkpilot.recording.synthetic import synthetic_metadata, synthetic_tick

SECONDS = 60
BUDGET_MB = 20.0


def main() -> int:
    with tempfile.TemporaryDirectory() as d:
        results = {}
        for quality in (90, 80):
            path = Path(d) / f"ep_q{quality}.mcap"
            ticks = [synthetic_tick(i) for i in range(SECONDS * 100)]
            w = EpisodeWriter(path, synthetic_metadata(), jpeg_quality=quality)
            t0 = time.perf_counter()
            for kw in ticks:
                w.write_tick(**kw)
            w.finish({"outcome": "success"})
            write_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            n = sum(1 for _ in EpisodeReader(path).iter_ticks())
            read_s = time.perf_counter() - t0
            info = inspect_file(path)
            results[quality] = {"bytes": info["bytes"], "mb_per_min": info["bytes"] / 1e6 * 60 / SECONDS,
                                "write_ms_per_tick": 1e3 * write_s / len(ticks),
                                "read_s_per_min": read_s * 60 / SECONDS, "ticks": n}
            print(f"jpeg q{quality}: {results[quality]['mb_per_min']:.2f} MB/min, write "
                  f"{results[quality]['write_ms_per_tick']:.3f} ms/tick, read "
                  f"{results[quality]['read_s_per_min']:.2f} s/min (decoded images)")
    default = results[90]
    print(json.dumps({"benchmark": "recording_size", "seconds": SECONDS, "budget_mb_per_min": BUDGET_MB,
                      "mb_per_min": round(default["mb_per_min"], 3),
                      "mb_per_min_jpeg80": round(results[80]["mb_per_min"], 3),
                      "write_ms_per_tick": round(default["write_ms_per_tick"], 4),
                      "read_s_per_min": round(default["read_s_per_min"], 3),
                      "within_budget": default["mb_per_min"] <= BUDGET_MB}))
    return 0 if default["mb_per_min"] <= BUDGET_MB else 1


if __name__ == "__main__":
    sys.exit(main())
