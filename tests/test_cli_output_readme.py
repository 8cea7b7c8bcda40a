"""The README points only to files in the repository: every relative Markdown link and every path written
as code (`parkpilot/loop.py`, `docs/recording_format.md`, a module named by its folder such as
`model/config.py`) must name something that exists here, and nothing may point outside the repository
(`../...`). Topics and system paths (`/sensors/imu`, `/dev/null`), placeholders (`NAME.mcap`, `DIR/summary.json`) and output files a command writes (bare names
such as `summary.json`) are not paths into the repository and are not checked."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOP = ("parkpilot/", "tests/", "docs/", "scenes/", "configs/", "benchmarks/", ".ci/")
EXT = re.compile(r"\.(py|md|toml|png|jpg|json|mcap|txt|ya?ml|sh|tex|csv|dbc|asc|blf|log)$")


def _links(text: str) -> list[str]:
    return [m.group(1).split("#")[0] for m in re.finditer(r"\]\(([^)\s]+)\)", text)
            if not re.match(r"[a-z]+:", m.group(1)) and not m.group(1).startswith("#")]


def _code_paths(text: str) -> list[str]:
    out = []
    for m in re.finditer(r"`([^`\s]+)`", text):
        tok = m.group(1).rstrip(".,:;")
        if tok.startswith("../"):
            out.append(tok)                       # outside the repository, whatever it names
            continue
        if tok.startswith(("/", "~")):
            continue                              # a topic (/sensors/imu) or a system path (/dev/null)
        if re.search(r"[*{}<>|$=()\[\]]", tok) or re.search(r"(^|/)[A-Z][A-Z_]+(\.|/|$)", tok):
            continue                              # a pattern or a placeholder (NAME.mcap, DIR/...)
        if tok.startswith(TOP) or ("/" in tok and EXT.search(tok)):
            out.append(tok)
    return out


def _exists(rel: str) -> bool:
    if rel.startswith(("../", "/", "~")):
        return False                              # outside the repository
    p = (ROOT / rel).resolve()
    if ROOT not in p.parents and p != ROOT:
        return False
    if p.exists():
        return True
    # a module named from its package (`model/config.py` in the section on parkpilot/learning/)
    return any(ROOT.glob(f"parkpilot/**/{rel.rstrip('/')}"))


def test_readme_points_only_to_files_in_the_repository():
    text = (ROOT / "README.md").read_text()
    targets = _links(text) + _code_paths(text)
    assert len(targets) > 10                      # the checker does find the README's paths
    missing = sorted({t for t in targets if not _exists(t)})
    assert missing == [], f"README.md points to files that are not in the repository: {missing}"


def test_the_checker_catches_bad_paths():
    assert not _exists("../shared/ARCHITECTURE.md")
    assert not _exists("docs/no_such_file.md")
    assert _exists("docs/recording_format.md") and _exists("model/config.py")
    assert _code_paths("see `../X.md`, `parkpilot/nope.py`, `NAME.mcap`, `summary.json`, `DIR/a.png`, "
                       "`/sensors/imu`") == ["../X.md", "parkpilot/nope.py"]
    assert _links("[a](docs/x.md#part) [b](https://x.org) [c](#anchor)") == ["docs/x.md"]
