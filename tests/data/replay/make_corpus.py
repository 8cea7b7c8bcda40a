"""Regenerate the process-replay corpus (tests/test_process_replay.py): a few seconds of each driver on
scenes/default.toml, cameras off, written by the same code paths as `parkpilot collect` and `parkpilot
drive` (the episode runner; the drive session with posted keys).

    .venv/bin/python tests/data/replay/make_corpus.py

Run it when the recording format or the stack's behaviour changes on purpose: `replay --check` then
reports the first difference on the old files; check that it is the change you meant, regenerate, and
commit the new files. The files are rewritten in place (nothing else is touched)."""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
SCENE = str(ROOT / "scenes" / "default.toml")
SECONDS = 4.0


def expert(name: str, range_: str, seed: int, tmp: Path) -> Path:
    """An episode of the episode runner (`collect`), ended by the judge's time-out after SECONDS."""
    from parkpilot.collection import CollectConfig, run_episode
    from parkpilot.evaluation.outcome import JudgeConfig
    cfg = CollectConfig(scene=SCENE, episodes=1, range=range_, seed=seed, out=str(tmp / name), keep_all=True,
                        cameras=False, long_timeout_factor=1.0, judge=JudgeConfig(timeout_s=SECONDS))
    result = run_episode(cfg, 0)
    return Path(result.file)


# (tick, key, down): throttle and a left turn, Tab (the supervisor refuses: no autonomy), full brake,
# G into reverse at standstill, a little throttle backwards with the wheel to the right.
KEYS = [(0, "w", True), (30, "a", True), (60, "tab", True), (70, "a", False), (80, "w", False),
        (80, "space", True), (140, "space", False), (150, "g", True), (152, "g", False), (160, "w", True),
        (165, "d", True), (185, "w", False), (190, "s", True), (195, "d", False)]


def keyboard(name: str, seed: int, tmp: Path) -> Path:
    """A drive of the drive session (`drive`, headless), keys posted as the window posts them."""
    from parkpilot.app.session import DriveOptions, DriveSession
    session = DriveSession(DriveOptions(scene=SCENE, seed=seed, out=str(tmp / name), render_cameras=False))
    for i in range(int(round(SECONDS / 0.02))):
        for _, key, down in (k for k in KEYS if k[0] == i):
            if key == "tab":
                session.request_engage()
            else:
                session.key(key, down)
        session.tick()
    return session.close().path


def main() -> int:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        made = {"expert_short.mcap": expert("short", "short", 7, tmp),
                "expert_long.mcap": expert("long", "long", 1001, tmp),
                "keyboard.mcap": keyboard("keyboard", 5, tmp)}
        for name, src in made.items():
            shutil.copyfile(src, HERE / name)
            print(f"{HERE / name}: {src.stat().st_size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
