"""README.md's headline tables, copied out of the generated reports (``quadgait report readme``).

The front page shows the selector benchmark's systems table and the paper report's claims table.
They are not typed by hand: this module cuts them out of ``reports/selector/README.md`` and
``reports/paper/README.md``, with each report's provenance line, and writes them between marker
comments in README.md, so the front page can only ever say what the reports say.
"""

from __future__ import annotations

import posixpath
import re
from dataclasses import dataclass
from pathlib import Path

from envs.errors import ConfigError
from envs.files import write_text_atomic


@dataclass(frozen=True)
class GeneratedBlock:
    """One generated block of README.md: which report section it is cut from."""

    marker: str  # the name in <!-- generated:NAME --> … <!-- /generated:NAME -->
    report: str  # the report, relative to the repository root (POSIX form)
    heading: str  # the report's heading line the block starts at
    title: str  # the block's own heading in README.md


BLOCKS = (
    GeneratedBlock(
        "selector-systems",
        "reports/selector/README.md",
        "## The systems compared",
        "### The gait-selection benchmark: the systems compared",
    ),
    GeneratedBlock(
        "paper-claims",
        "reports/paper/README.md",
        "## Claims",
        "### The paper's claims, reproduced",
    ),
)

# The lines of a report's head that say which commit and versions made its numbers.
PROVENANCE_PREFIXES = ("Rows from more than one commit", "Made at commit")

_LINK = re.compile(r"(\]\()([^)\s]+)(\))")
_SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)


def start_marker(name: str) -> str:
    return f"<!-- generated:{name} -->"


def end_marker(name: str) -> str:
    return f"<!-- /generated:{name} -->"


def _rebase_links(text: str, report: str) -> str:
    """Rewrites the report's relative links so that they resolve from the repository root.

    A report links its own sections (``#transition``) and files beside it (``map/``); copied into
    README.md those must name the report's folder. Absolute URLs are left alone.
    """
    folder = posixpath.dirname(report)

    def rebase(match: re.Match[str]) -> str:
        target = match.group(2)
        if _SCHEME.match(target) or target.startswith("/"):
            return match.group(0)
        if target.startswith("#"):
            target = report + target
        else:
            target = posixpath.normpath(posixpath.join(folder, target))
        return match.group(1) + target + match.group(3)

    return _LINK.sub(rebase, text)


def extract_block(report_text: str, block: GeneratedBlock) -> str:
    """The block's text: the section from the report's heading through the end of the section's
    first table (under the block's own title), a line naming the report, and the report's
    provenance lines."""
    lines = report_text.splitlines()
    provenance = [line for line in lines if line.startswith(PROVENANCE_PREFIXES)]
    if not any(line.startswith("Made at commit") for line in provenance):
        raise ConfigError(f"{block.report}: no 'Made at commit' line (regenerate the report)")
    try:
        start = lines.index(block.heading)
    except ValueError:
        raise ConfigError(
            f"{block.report}: no section {block.heading!r} (regenerate the report)"
        ) from None
    end = start + 1
    while end < len(lines) and not lines[end].startswith("|"):
        if lines[end].startswith("#"):  # the next section began before any table
            raise ConfigError(f"{block.report}: section {block.heading!r} has no table")
        end += 1
    if end == len(lines):
        raise ConfigError(f"{block.report}: section {block.heading!r} has no table")
    while end < len(lines) and lines[end].startswith("|"):
        end += 1
    section = _rebase_links("\n".join(lines[start + 1 : end]), block.report)
    source = f"Copied from [`{block.report}`]({block.report}) by `quadgait report readme`."
    return "\n\n".join([f"{block.title}\n{section}", source, *provenance])


def replace_between_markers(readme_text: str, name: str, content: str) -> str:
    """``readme_text`` with what lies between the two markers of ``name`` replaced by
    ``content``; each marker must occur exactly once, the start before the end."""
    start, end = start_marker(name), end_marker(name)
    for marker in (start, end):
        count = readme_text.count(marker)
        if count != 1:
            raise ConfigError(f"README: marker {marker} occurs {count} times, expected once")
    head, rest = readme_text.split(start)
    if end not in rest:
        raise ConfigError(f"README: marker {end} comes before {start}")
    _, tail = rest.split(end)
    return f"{head}{start}\n{content}\n{end}{tail}"


def render_readme(readme_text: str, root: Path) -> str:
    """README.md's text with every generated block rewritten from the reports under ``root``."""
    for block in BLOCKS:
        path = root / block.report
        if not path.is_file():
            raise ConfigError(f"{block.report}: missing (`quadgait report` writes it)")
        content = extract_block(path.read_text(encoding="utf-8"), block)
        readme_text = replace_between_markers(readme_text, block.marker, content)
    return readme_text


def update_readme(readme: Path, root: Path) -> list[GeneratedBlock]:
    """Rewrites the generated blocks of ``readme`` from the reports under ``root`` (atomically:
    a killed run leaves the old README); returns the blocks written."""
    if not readme.is_file():
        raise ConfigError(f"{readme}: missing (the README whose tables to regenerate)")
    text = render_readme(readme.read_text(encoding="utf-8"), root)
    write_text_atomic(readme, text)
    return list(BLOCKS)
