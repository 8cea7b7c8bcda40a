"""The screenshots of docs/driving.md, rendered headless from the real app (posted keys, lockstep):

    .venv/bin/python -m parkpilot.app.screenshots docs/

writes driving_aids.png (D: predicted path, distance bands), driving_reverse.png (R: the rear view with
guide lines) and driving_long.png (a long-range start: route and minimap)."""
from __future__ import annotations

import os
import sys
from pathlib import Path


def _app(out: Path, **kw):
    from parkpilot.app.session import DriveOptions, DriveSession
    from parkpilot.app.window import AppConfig, DriveApp
    s = DriveSession(DriveOptions(out=str(out), record=False, **kw))
    return DriveApp(s, AppConfig(headless=True, lockstep=True))


def _frames(app, n: int, keys=()) -> None:
    from parkpilot.app.keyscript import post_key
    for k, down in keys:
        post_key(k, down)
    for _ in range(n):
        app.frame()


def main(out_dir: str = "docs") -> list[Path]:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    out = Path(out_dir)
    shots = []
    app = _app(out, seed=3)
    _frames(app, 2, [("=", True), ("=", False), ("=", True), ("=", False)])
    _frames(app, 30, [("w", True)])
    _frames(app, 40, [("w", False), ("space", True)])
    _frames(app, 25, [("space", False), ("d", True), ("d", False), ("d", True), ("d", False), ("d", True),
                      ("d", False)])
    shots.append(app.save_screenshot(out / "driving_aids.png"))
    _frames(app, 25, [("g", True), ("g", False), ("a", True)])
    _frames(app, 10, [("a", False)])
    shots.append(app.save_screenshot(out / "driving_reverse.png"))
    app.session.close(save=False)
    app = _app(out, seed=5, range="long")
    _frames(app, 20)
    shots.append(app.save_screenshot(out / "driving_long.png"))
    app.session.close(save=False)
    return shots


if __name__ == "__main__":
    for p in main(*sys.argv[1:2]):
        print(p)
