"""The pipeline's report: OUT/report.md, Markdown with links to the plots the stages wrote (training
curves, the driven paths of every evaluation), built only from the files in OUT (so it can be rebuilt)."""
from __future__ import annotations

import json
import time
from pathlib import Path

from parkpilot.config import to_dict
from parkpilot.pipeline import STAGES, trained_checkpoint

COLUMNS = (("TSR", "tsr", 100, ".0f", " %"), ("TFR", "tfr", 100, ".0f", " %"), ("NTR", "ntr", 100, ".0f", " %"),
           ("CR", "cr", 100, ".0f", " %"), ("other", "other_rate", 100, ".0f", " %"), ("APE", "ape_m", 1, ".3f", " m"),
           ("AOE", "aoe_deg", 1, ".2f", "°"), ("AOT", "aot_s", 1, ".1f", " s"))


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _cell(v, scale, fmt, unit) -> str:
    return "–" if v is None else f"{v * scale:{fmt}}{unit}"


def metric_table(out: Path) -> list[str]:
    lines = ["| driver | range | episodes | " + " | ".join(c[0] for c in COLUMNS) + " | paths |",
             "|---" * (len(COLUMNS) + 4) + "|"]
    for prefix, who in (("eval", "shipped model (`model/`)"), ("expert", "expert (reference)")):
        for rng in ("short", "long"):
            s = _read(out / f"{prefix}_{rng}" / "summary.json")
            if not s:
                continue
            cells = [_cell(s.get(key), scale, fmt, unit) for _, key, scale, fmt, unit in COLUMNS]
            png = f"{prefix}_{rng}/paths.png"
            lines.append(f"| {who} | {rng} | {s.get('episodes')} | " + " | ".join(cells) +
                         f" | [{png}]({png}) |")
    return lines


def training_lines(train_dir: Path, title: str) -> list[str]:
    """One training run's paragraph: steps, time, best validation, and its curves."""
    prov = _read(trained_checkpoint(train_dir) / "provenance.json")
    if not prov:
        return [f"{title}: no trained checkpoint.", ""]
    fig = prov.get("figures") or {}
    l2 = {k: (fig.get("metrics") or {}).get(k, {}).get("l2") for k in ("all", "short", "long", "near_parked")}
    start = f", warm-started from `{prov['warm_start']['path']}`" if prov.get("warm_start") else ""
    return [f"{title}: {prov.get('steps')} steps, {prov.get('samples')} samples, {prov.get('train_minutes', 0):.1f} "
            f"min on {prov.get('world_size')} process(es){start}; best validation (open loop) at step "
            f"{fig.get('step')}: L2 {_cell(l2['all'], 1, '.3f', ' m')} (short-range episodes "
            f"{_cell(l2['short'], 1, '.3f', ' m')}, long {_cell(l2['long'], 1, '.3f', ' m')}, near parked cars "
            f"{_cell(l2['near_parked'], 1, '.3f', ' m')}).", "",
            f"![training curves]({train_dir.name}/curves.png)", ""]


def write_report(out: Path, config, state: dict) -> Path:
    out = Path(out)
    data = _read(out / "data" / "summary.json")
    prov = _read(trained_checkpoint(out / "train") / "provenance.json")
    shipped = _read(out / "model" / "provenance.json")
    stages = state.get("stages", {})
    perturbed = f", perturbed (sigma {config.perturb})" if config.perturb else ""
    size = sum(f.stat().st_size for f in (out / "model").rglob("*") if f.is_file()) if (out / "model").exists() else 0
    lines = [
        "# parkpilot pipeline report", "",
        f"Written {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC by `parkpilot pipeline --out {out}`; "
        f"code at commit `{prov.get('git_commit') or '?'}`.", "",
        "## Stages", "",
        "| stage | wall time |", "|---|---|",
        *[f"| {name} | {stages.get(name, {}).get('wall_s', 0) / 60:.1f} min |" for name in
          STAGES if name != "report" and name in stages],
        "", "## Configuration", "", "```toml", "[pipeline]",
        *[f"{k} = {json.dumps(v)}" for k, v in to_dict(config).items()], "```", "",
        "## Demonstrations", "",
        (f"{data.get('episodes')} expert episodes (seeds {config.seed}..{config.seed + config.episodes - 1}, "
         f"{config.range} range{perturbed}): success {data.get('success')}, {data.get('kept')} kept as training data, "
         f"{data.get('bytes', 0) / 1e9:.2f} GB, in `data/`." if data else "no collection summary"), "",
        "## Training", "",
        *(training_lines(out / "pretrain", "Pretraining (`pretrain/`, the warm start of the model below)")
          if config.pretrain_config else []),
        *training_lines(out / "train", "The model (`train/`)"),
        "## Closed loop", "",
        f"Seeds {config.eval_seed} onwards (never used for training), planner latency "
        f"{config.planner_latency_s} s, through the safety supervisor. The model row is the shipped folder "
        f"`model/` ({shipped.get('shipped', {}).get('weights', '?')} weights, {size / 1e6:.1f} MB), the file "
        f"that would be committed.", "",
        *metric_table(out), "",
        "TSR: target success; TFR: in the target slot, outside the success bounds; NTR: stopped in another "
        "slot; CR: collision; other: a time-out or stopped outside any slot; APE / AOE: position / orientation "
        "error of successes; AOT: their parking time (evaluation/closed_loop.py has the definitions).", "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
