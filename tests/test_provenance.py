"""Reproducibility: the Python side installs exactly requirements.lock, a pyproject.toml changed
without `make lock` fails in one line, and every result names the versions that made it."""

from __future__ import annotations

import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from envs.provenance import (
    PACKAGES,
    code_changed,
    describe_versions,
    git_commit,
    mixed_versions,
    stamp,
    versions,
)

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "requirements.lock"


def _pins() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        if line and not line[0].isspace() and "==" in line and not line.startswith("#"):
            name, version = line.split(" ")[0].split("==")
            pins[name.lower()] = version
    return pins


def test_the_installed_libraries_are_the_locked_ones() -> None:
    pins = _pins()
    assert len(pins) > 50  # every transitive dependency, not only the direct ones
    for name in (*PACKAGES, "maturin", "pytest", "ray", "uv"):
        assert metadata.version(name) == pins[name], name


def test_the_lock_check_fails_in_one_line_when_pyproject_changes(tmp_path: Path) -> None:
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    shutil.copy(LOCK, tmp_path / "requirements.lock")
    check = [sys.executable, str(ROOT / ".ci" / "lock.py"), "check"]
    ok = subprocess.run([*check, str(tmp_path / "requirements.lock")], capture_output=True)
    assert ok.returncode == 0, ok.stderr
    text = (tmp_path / "pyproject.toml").read_text()
    (tmp_path / "pyproject.toml").write_text(
        text.replace('"rich>=13",', '"rich>=13",\n    "requests>=2",', 1)
    )
    bad = subprocess.run(
        [*check, str(tmp_path / "requirements.lock")], capture_output=True, text=True
    )
    assert bad.returncode == 1
    assert bad.stderr.count("\n") == 1 and "make lock" in bad.stderr
    # A change that is not about dependencies (a description, a tool's setting) needs no lock.
    (tmp_path / "pyproject.toml").write_text(text.replace("line-length = 100", "line-length = 99"))
    assert subprocess.run([*check, str(tmp_path / "requirements.lock")]).returncode == 0


def test_a_stamp_names_the_commit_the_libraries_the_compiler_and_the_machine() -> None:
    stamped = stamp({"x": 1})
    v = stamped["versions"]
    assert stamped["x"] == 1
    assert v["mujoco"] == metadata.version("mujoco") and v["torch"] == metadata.version("torch")
    assert v["rustc"].startswith("rustc 1.") and isinstance(v["git_dirty"], bool)
    assert len(v["git_commit"]) == 40 or v["git_commit"] == "unknown"
    assert stamped["machine"]["cores"] >= 1 and stamped["machine"]["cpu_model"]
    assert f"mujoco {v['mujoco']}" in describe_versions(v)


def test_a_report_names_the_rows_made_with_other_versions() -> None:
    now = versions()
    assert mixed_versions([("a", now), ("b", dict(now))]) is None
    older = {**now, "mujoco": "4.0.0"}
    line = mixed_versions([("a", now), ("b", older), ("c", None)])
    assert line is not None and "\n" not in line
    assert "b, c were not made with" in line and f"mujoco {now['mujoco']}" in line
    every = mixed_versions([("b", older), ("c", None)])
    assert every is not None and every.startswith("**Stale**: none of these 2 results")
    # Another commit alone is not another version (the rows say their commit separately).
    assert mixed_versions([("a", {**now, "git_commit": "0" * 40})]) is None


def test_a_report_says_when_its_rows_come_from_more_than_one_commit() -> None:
    from envs.provenance import provenance_lines

    now = versions()
    one = provenance_lines([("a", now), ("b", dict(now))])
    assert not any("more than one commit" in line for line in one)
    other = {**now, "git_commit": "f" * 40}
    lines = provenance_lines([("a", now), ("b (kept trials)", other)])
    mixed = [line for line in lines if "more than one commit" in line]
    assert len(mixed) == 1 and "`ffffffffffff`: b (kept trials)" in mixed[0]


def test_a_changed_result_leaves_the_code_clean_and_a_changed_module_does_not(
    tmp_path: Path,
) -> None:
    # make scoreboard writes reports/ and the shipped policy one step after another at one
    # commit: the later steps must still stamp that commit as clean.
    def git(*args: str) -> None:
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    results = ("reports/selector/README.md", "policies/selector-ppo/policy.json", "runs/r/a.csv")
    for f in (*results, "policies/a.py"):
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("0\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "0")
    for f in results:
        (tmp_path / f).write_text("1\n")
    assert not code_changed(tmp_path)
    (tmp_path / "policies/a.py").write_text("1\n")
    assert code_changed(tmp_path)


def test_a_commit_of_results_alone_leaves_the_stamped_commit_where_it_was(
    tmp_path: Path,
) -> None:
    # make scoreboard runs for longer than a session: the results its first steps commit must
    # not move the commit that its later steps stamp.
    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)
        return done.stdout.decode().strip()

    def commit(message: str) -> str:
        git("add", ".")
        git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", message)
        return git("rev-parse", "HEAD")

    git("init", "-q")
    (tmp_path / "envs").mkdir()
    (tmp_path / "envs/a.py").write_text("0\n")
    code = commit("code")
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports/README.md").write_text("0\n")
    assert commit("results") != code
    assert git_commit(tmp_path) == code
    (tmp_path / "README.md").write_text("the tables copied from reports/\n")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs/a.txt").write_text("0\n")
    commit("the README's tables and the docs")
    assert git_commit(tmp_path) == code
    (tmp_path / "envs/a.py").write_text("1\n")
    assert git_commit(tmp_path) == code + "+dirty"
    assert git_commit(tmp_path / "nowhere") == "unknown"
