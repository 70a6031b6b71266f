"""Keeps requirements.lock honest: `stamp` writes into the lock a digest of what pyproject.toml
asks for (dependencies, extras, build requirements, Python); `check` fails in one line when
pyproject.toml has changed since the lock was made. Standard library only: it runs before the
virtual environment exists."""

from __future__ import annotations

import hashlib
import json
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MARK = "# pyproject-sha256: "


def digest(pyproject: Path) -> str:
    data = tomllib.loads(pyproject.read_text())
    project = data.get("project", {})
    wanted = {
        "dependencies": project.get("dependencies", []),
        "optional-dependencies": project.get("optional-dependencies", {}),
        "requires-python": project.get("requires-python"),
        "build-system": data.get("build-system", {}).get("requires", []),
    }
    return hashlib.sha256(json.dumps(wanted, sort_keys=True).encode()).hexdigest()


def recorded(lock: Path) -> str | None:
    for line in lock.read_text().splitlines():
        if line.startswith(MARK):
            return line[len(MARK) :].strip()
    return None


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("check", "stamp"):
        print("usage: lock.py check|stamp LOCKFILE", file=sys.stderr)
        return 2
    # The pyproject.toml beside the lock (a relative lock path is taken from the repository).
    command, lock = argv[0], ROOT / argv[1]
    want = digest(lock.parent / "pyproject.toml")
    if command == "stamp":
        lines = [ln for ln in lock.read_text().splitlines() if not ln.startswith(MARK)]
        lock.write_text("\n".join([MARK + want, *lines]) + "\n")
        return 0
    if not lock.exists():
        print(f"error: {lock.name} is missing: run `make lock`", file=sys.stderr)
        return 1
    if recorded(lock) != want:
        print(
            f"error: pyproject.toml's dependencies changed since {lock.name} was made: "
            "run `make lock` and commit the lock",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
