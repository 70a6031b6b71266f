"""What made a result: the project's commit, the pinned libraries, the compiler and the machine.

Every result file (``metrics.json``, ``summary.json``, ``run.json``, ``export.json``, the bench
JSONs) carries :func:`stamp`'s ``versions`` and ``machine`` blocks, so a number can always be
traced to the physics engine and code that produced it, and a report can tell when its rows
come from different versions (:func:`mixed_versions`)."""

from __future__ import annotations

import functools
import json
import os
import platform
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from envs.files import strict, write_json, write_text_atomic

ROOT = Path(__file__).resolve().parent.parent

PACKAGES = ("mujoco", "torch", "stable-baselines3", "sb3-contrib", "numpy", "gymnasium")
"""The Python distributions whose versions a result records."""

COMPARED = ("mujoco", "torch", "stable-baselines3", "sb3-contrib", "numpy", "gymnasium", "rustc")
"""The versions that must agree for two results to be comparable (the commit may differ: a
report says which rows are stale by commit separately)."""


OUTPUTS = (":(exclude)reports", ":(exclude)runs", ":(exclude,glob)policies/*/**")
"""Tracked folders that hold results, not code (the reports, the committed training runs, the
shipped policy): a change there does not make the code dirty (``make scoreboard`` regenerates
them one after another at one commit)."""
PROSE = (":(exclude)docs", ":(exclude,glob)**/*.md")
"""The documentation: it changes no result either (README.md's tables are copied from the
reports, ``quadgait report readme``, and are committed with them)."""
NOT_CODE = (*OUTPUTS, *PROSE)


def git_commit(root: Path = ROOT) -> str:
    """The commit of the checkout's code (``unknown`` outside git): the last commit that changed
    a file other than the results and the documentation (:data:`NOT_CODE`), with ``+dirty`` for
    local changes to such files. A commit that only adds results (and the README's tables
    copied from them) leaves it where it was, so a long ``make scoreboard`` can be split over
    sessions, its first results committed between them, and every row still names one commit."""
    try:
        head = _git("log", "-1", "--format=%H", "--", ".", *NOT_CODE, cwd=root) or _git(
            "rev-parse", "HEAD", cwd=root
        )
        dirty = code_changed(root)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def code_changed(root: Path = ROOT) -> bool:
    """Whether a tracked file of the checkout at ``root`` other than a result or the
    documentation (:data:`NOT_CODE`) has changed."""
    return bool(
        _git("status", "--porcelain", "--untracked-files=no", "--", ".", *NOT_CODE, cwd=root)
    )


def _git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(
        ["git", *args], cwd=cwd, capture_output=True, text=True, check=True
    ).stdout.strip()


_COMMIT_AT_START = git_commit()
"""The commit when the process started (the first import of this module)."""


def _distribution_version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def _rustc_version() -> str:
    try:
        from envs import _core
    except ImportError:
        return "unknown (native module not built)"
    return str(getattr(_core, "RUSTC_VERSION", "unknown"))


def versions() -> dict[str, Any]:
    """The commit (``git_commit`` without the ``+dirty`` suffix, ``git_dirty``), Python, the
    pinned libraries of :data:`PACKAGES` and the Rust compiler that built ``envs._core``, as
    they were when this process first imported the module (:data:`_COMMIT_AT_START`): the code
    that is running, even when the checkout moves on under a long job."""
    commit = _COMMIT_AT_START
    return {
        "quadgait": _distribution_version("quadgait"),
        "git_commit": commit.removesuffix("+dirty"),
        "git_dirty": commit.endswith("+dirty"),
        "python": platform.python_version(),
        **{name: _distribution_version(name) for name in PACKAGES},
        "rustc": _rustc_version(),
    }


@functools.cache
def machine() -> dict[str, Any]:
    """The CPU model, the cores this process may use and all the machine has, and the OS."""
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        model = platform.processor() or "unknown"
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        usable = os.cpu_count() or 1
    return {
        "cpu_model": model,
        "cores": usable,
        "cores_total": os.cpu_count() or 1,
        "system": f"{platform.system()} {platform.release()}",
        "arch": platform.machine(),
    }


def stamp(payload: Mapping[str, Any]) -> dict[str, Any]:
    """``payload`` with ``versions`` (:func:`versions`) and ``machine`` (:func:`machine`)."""
    return {**payload, "versions": versions(), "machine": machine()}


def write_result(path: Path, payload: Mapping[str, Any]) -> None:
    """Writes the result ``payload`` as strict JSON, atomically, stamped (:func:`stamp`)."""
    write_json(path, stamp(payload))


def mixed_versions(
    stamps: Iterable[tuple[str, Mapping[str, Any] | None]],
    reference: Mapping[str, Any] | None = None,
) -> str | None:
    """One line for the top of a report naming the results (``stamps``: a result's name with
    its ``versions`` block, None for one written before results were stamped) that were not
    made with the ``reference`` versions (by default this installation's, the pinned ones), or
    None when every one was."""
    ref = versions() if reference is None else reference
    key = {k: ref.get(k) for k in COMPARED}
    items = list(stamps)
    stale = [name for name, v in items if v is None or {k: v.get(k) for k in COMPARED} != key]
    if not stale:
        return None
    pinned = f"mujoco {key['mujoco']}, torch {key['torch']} and {key['rustc']}"
    if len(stale) == len(items):
        return (
            f"**Stale**: none of these {len(items)} results was made with the pinned versions "
            f"({pinned}), or they record none; rerun them before comparing them with new ones."
        )
    return (
        f"**Mixed versions**: {', '.join(stale)} {'was' if len(stale) == 1 else 'were'} not made "
        f"with the pinned versions ({pinned}), or record none; rerun them before comparing."
    )


def emit_result(result: Mapping[str, Any], out: Path | None) -> dict[str, Any]:
    """Stamps a benchmark's ``result``, prints it as JSON and, with ``out``, writes it there;
    returns the stamped result."""
    stamped = stamp(result)
    text = json.dumps(strict(stamped), indent=2, allow_nan=False)
    print(text)
    if out is not None:
        write_text_atomic(out, text + "\n")
    return stamped


def describe_versions(v: Mapping[str, Any]) -> str:
    """One line naming the commit and versions of a ``versions`` block."""
    dirty = " (uncommitted changes)" if v.get("git_dirty") else ""
    libraries = ", ".join(f"{k} {v.get(k)}" for k in PACKAGES)
    commit = str(v.get("git_commit", "unknown"))[:12]
    return (
        f"Made at commit `{commit}`{dirty} with {libraries}, Python {v.get('python')} and "
        f"{v.get('rustc')}."
    )


def provenance_lines(stamps: Sequence[tuple[str, Mapping[str, Any] | None]]) -> list[str]:
    """A report's lines on what made its rows: the mixed-versions warning naming the stale rows
    (:func:`mixed_versions`), if any; which rows come from which commit, when more than one;
    then the versions of the first stamped row."""
    lines = []
    warning = mixed_versions(stamps)
    if warning:
        lines.append(warning)
    commits: dict[str, list[str]] = {}
    for name, v in stamps:
        if v is not None:
            commits.setdefault(str(v.get("git_commit", "unknown"))[:12], []).append(name)
    if len(commits) > 1:
        lines.append(
            "Rows from more than one commit: "
            + "; ".join(f"`{c}`: {', '.join(names)}" for c, names in commits.items())
            + "."
        )
    first = next((v for _, v in stamps if v), None)
    if first is not None:
        lines += ["", describe_versions(first)]
    return lines
