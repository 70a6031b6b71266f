"""README.md is the front door: short, its headline tables the reports' own (copied by
``quadgait report readme``), and every relative link in it and in docs/ resolves. Reads files
only: no MuJoCo, no simulation."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from app.readme_tables import BLOCKS, end_marker, render_readme, start_marker, update_readme
from envs.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
MAX_README_LINES = 250

_FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)
_INLINE_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)


def _prose(text: str) -> str:
    """The text without code blocks and code spans, where a `](…)` or a `#` is not markdown."""
    return _INLINE_CODE.sub("", _FENCE.sub("", text))


def _anchors(path: Path) -> set[str]:
    """The heading anchors GitHub gives ``path``'s headings (lowercase, punctuation dropped,
    spaces to hyphens, repeats numbered)."""
    anchors: set[str] = set()
    for line in _FENCE.sub("", path.read_text(encoding="utf-8")).splitlines():
        if match := re.match(r"#{1,6}\s+(.*)", line):
            slug = re.sub(r"[^\w\- ]", "", match.group(1).strip().lower()).replace(" ", "-")
            candidate, n = slug, 0
            while candidate in anchors:
                n += 1
                candidate = f"{slug}-{n}"
            anchors.add(candidate)
    return anchors


def test_the_readme_is_at_most_250_lines() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md has {len(lines)} lines"


def test_the_readme_states_the_test_command_ci_runs() -> None:
    # .ci/run runs the README's test command; the two must stay the same command.
    ci_command = (ROOT / ".ci" / "run").read_text(encoding="utf-8").strip().splitlines()[-1]
    assert ci_command == "make test"
    assert any(line.startswith("make test   # ") for line in README.read_text().splitlines())


def test_the_committed_tables_are_the_reports_tables(tmp_path: Path) -> None:
    copy = tmp_path / "README.md"
    shutil.copyfile(README, copy)
    written = update_readme(copy, root=ROOT)
    assert [b.marker for b in written] == [b.marker for b in BLOCKS]
    committed = README.read_text(encoding="utf-8")
    assert copy.read_text(encoding="utf-8") == committed, (
        "README.md's generated tables differ from reports/: run `quadgait report readme`"
    )
    for block in BLOCKS:  # the tables are there, not just the markers
        inside = committed.split(start_marker(block.marker))[1].split(end_marker(block.marker))[0]
        assert "\n|---" in inside and "Made at commit" in inside


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page: Path) -> None:
    broken = []
    for target in _LINK.findall(_prose(page.read_text(encoding="utf-8"))):
        if _SCHEME.match(target):
            continue  # a web address: not checked offline
        path_part, _, anchor = target.partition("#")
        resolved = (page.parent / path_part).resolve() if path_part else page
        if not resolved.exists():
            broken.append(f"{target}: no such file")
        elif anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved):
            broken.append(f"{target}: no heading #{anchor}")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


def test_a_missing_marker_is_a_config_error() -> None:
    text = README.read_text(encoding="utf-8")
    name = BLOCKS[0].marker
    with pytest.raises(ConfigError, match=re.escape(end_marker(name))):
        render_readme(text.replace(end_marker(name), ""), ROOT)
    with pytest.raises(ConfigError, match=re.escape(start_marker(name))):
        render_readme(text.replace(start_marker(name), ""), ROOT)


def test_a_missing_report_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"reports/selector/README\.md: missing"):
        render_readme(README.read_text(encoding="utf-8"), tmp_path)
