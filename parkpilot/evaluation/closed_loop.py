"""Closed-loop evaluation figures: the paper's metrics over a set of episodes, and the open-loop
metrics of the trajectories a policy predicted along the way against the path the car then drove.

Definitions (per episode, from the judge in evaluation/outcome.py; N = episodes run):

- TSR, target success rate: success / N (centre within 0.6 m and heading within 10 deg of the target
  slot when the episode ends);
- TFR, target failure rate: target_failure / N (in the target slot, outside those bounds);
- NTR, not-target rate: not_target / N (stopped in another slot);
- CR, collision rate: collision / N;
- the rest (time-out, stopped outside any slot, planning failure) is reported as `other_rate`, with the
  count per outcome;
- APE / AOE, average position (m) / orientation (deg) error of the car's centre against the target slot
  over the successful episodes;
- AOT, average parking time (s) over the successful episodes (episode start to the judged end);
- planner latency p50 / p99 (ms) over every plan of every episode (the measured wall time, also when a
  fixed latency was modelled); emergency-brake firings: episodes in which the supervisor's emergency
  stop fired, and the total number of firings;
- open-loop L2 / Hausdorff / Fourier (trajectory_metrics.py): every plan's 30 points against the
  ground-truth rear-axle positions the car reached at t0 + k dt (k = 1..30), in the frame of its pose at
  t0 (padded with the last pose past the episode's end, as the training labels are); mean over plans.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from parkpilot.evaluation.trajectory_metrics import trajectory_metrics

OUTCOMES = ("success", "target_failure", "not_target", "collision", "timeout", "not_parked", "planning_failure")

CSV_FIELDS = ("index", "seed", "range", "driver", "outcome", "success", "position_error_m", "heading_error_deg",
              "sim_s", "still_s", "wall_s", "target", "collision", "emergency_stops", "soft_stops", "takeovers",
              "engage_refusals", "engaged_s", "plans", "planner_p50_ms", "planner_p99_ms", "mpc_p99_ms",
              "ticks_waited", "planner_errors", "driver_errors", "ol_l2_m", "ol_hausdorff_m", "ol_fourier",
              "file", "detail")


def open_loop_metrics(plans, track: np.ndarray) -> dict[str, float | None]:
    """plans: objects with t0, dt and points (N, 2) in the ego frame at t0; track: (T, 4) ground truth
    rows (t, x, y, yaw), times increasing. Means over the plans (None without any)."""
    track = np.asarray(track, dtype=float).reshape(-1, 4)
    if not len(plans) or len(track) < 2:
        return {"ol_l2_m": None, "ol_hausdorff_m": None, "ol_fourier": None, "ol_plans": 0}
    t = track[:, 0]
    yaw_u = np.unwrap(track[:, 3])
    preds, trues = [], []
    for p in plans:
        pts = np.asarray(p.points, dtype=float).reshape(-1, 2)
        q = p.t0 + p.dt * np.arange(1, len(pts) + 1)
        x0, y0, h0 = np.interp(p.t0, t, track[:, 1]), np.interp(p.t0, t, track[:, 2]), np.interp(p.t0, t, yaw_u)
        xs, ys = np.interp(q, t, track[:, 1]), np.interp(q, t, track[:, 2])    # clamps: the last pose repeats
        c, s = math.cos(h0), math.sin(h0)
        dx, dy = xs - x0, ys - y0
        trues.append(np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1))
        preds.append(pts)
    n = min(len(a) for a in preds)
    m = trajectory_metrics(np.stack([a[:n] for a in preds]), np.stack([a[:n] for a in trues]))
    return {"ol_l2_m": float(np.mean(m["l2"])), "ol_hausdorff_m": float(np.mean(m["hausdorff"])),
            "ol_fourier": float(np.mean(m["fourier"])), "ol_plans": len(preds)}


def _rate(k: int, n: int) -> float:
    return round(k / n, 4) if n else 0.0


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return round(float(np.mean(values)), 4) if values else None


def closed_loop_summary(results, *, latencies_ms=None) -> dict:
    """The paper's figures over EpisodeResults (collection.py) of one evaluation run.
    `latencies_ms`: every plan's latency (ms), pooled over the episodes; None: from the results' p50s."""
    n = len(results)
    counts = {k: 0 for k in OUTCOMES}
    for r in results:
        counts[r.outcome] = counts.get(r.outcome, 0) + 1
    succ = [r for r in results if r.success]
    lat = np.asarray(latencies_ms if latencies_ms is not None else [], dtype=float)

    def pct(q):
        return round(float(np.percentile(lat, q)), 2) if len(lat) else None

    out = {
        "episodes": n,
        "tsr": _rate(counts["success"], n),
        "tfr": _rate(counts["target_failure"], n),
        "ntr": _rate(counts["not_target"], n),
        "cr": _rate(counts["collision"], n),
        "other_rate": _rate(n - counts["success"] - counts["target_failure"] - counts["not_target"]
                            - counts["collision"], n),
        "outcomes": {k: v for k, v in counts.items() if v},
        "ape_m": _mean([r.position_error_m for r in succ]),
        "aoe_deg": _mean([r.heading_error_deg for r in succ]),
        "aot_s": _mean([r.sim_s for r in succ]),
        "planner_p50_ms": pct(50),
        "planner_p99_ms": pct(99),
        "emergency_episodes": sum(1 for r in results if r.emergency_stops),
        "emergency_stops": sum(r.emergency_stops for r in results),
        "soft_stops": sum(r.soft_stops for r in results),
        "ticks_waited": sum(r.ticks_waited for r in results),
        "ol_l2_m": _mean([r.ol_l2_m for r in results]),
        "ol_hausdorff_m": _mean([r.ol_hausdorff_m for r in results]),
        "ol_fourier": _mean([r.ol_fourier for r in results]),
    }
    by_range = {}
    for cls in ("short", "long"):
        rs = [r for r in results if r.range == cls]
        if rs:
            s = [r for r in rs if r.success]
            by_range[cls] = {"episodes": len(rs), "tsr": _rate(len(s), len(rs)),
                             "cr": _rate(sum(r.outcome == "collision" for r in rs), len(rs)),
                             "ape_m": _mean([r.position_error_m for r in s]),
                             "aoe_deg": _mean([r.heading_error_deg for r in s]),
                             "aot_s": _mean([r.sim_s for r in s])}
    out["by_range"] = by_range
    return out


def write_csv(path: str | Path, results) -> None:
    """One row per episode (CSV_FIELDS)."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in results:
            d = r.to_dict()
            w.writerow({k: ("" if d.get(k) is None else d.get(k)) for k in CSV_FIELDS})
