"""Result files are written atomically: a writer killed with SIGKILL at a random moment leaves
the old file or the new one, never a partial one."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

WRITER = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from envs.files import write_json

    path = Path(sys.argv[1])
    k = 0
    while True:  # big payloads, so that a kill lands inside a write
        write_json(path, {"k": k, "data": [float(k)] * 200_000})
        k += 1
    """
)


def test_a_writer_killed_at_random_moments_leaves_only_whole_files(tmp_path: Path) -> None:
    path = tmp_path / "metrics.json"
    rng = random.Random(7)
    seen = set()
    for _ in range(8):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(path)], cwd=Path(__file__).resolve().parent.parent
        )
        # Into the writes, whatever the machine's load: the first whole file is there, then a
        # random moment of the rewrites.
        deadline = time.monotonic() + 120
        while not path.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 0.6))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert path.exists()
        payload = json.loads(path.read_text())  # never truncated
        assert payload["data"] == [float(payload["k"])] * 200_000
        seen.add(payload["k"])
    assert seen, "the writer wrote"


def test_a_write_replaces_the_file_by_rename_and_leaves_no_temporary(tmp_path: Path) -> None:
    from envs.files import write_bytes_atomic, write_json

    path = tmp_path / "summary.json"
    write_json(path, {"a": 1.0, "b": float("nan")})
    first = path.stat().st_ino
    assert json.loads(path.read_text()) == {"a": 1.0, "b": None}  # strict JSON: NaN is null
    write_bytes_atomic(path, b"{}")
    # A new file renamed over the old one (another inode), not the old one truncated and
    # rewritten: a reader sees one or the other.
    assert path.stat().st_ino != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    assert oct(path.stat().st_mode & 0o777) == "0o644"
