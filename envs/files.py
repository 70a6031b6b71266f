"""Result files, written so that nothing is ever lost: atomic writes (a temporary file renamed
over the target), strict JSON (no NaN, numpy to plain numbers) and PNG figures. The bottom of the
Python layers: it imports nothing of the project's."""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def write_json(path: Path, payload: dict[str, Any]) -> None:
    """Writes ``payload`` as JSON atomically (:func:`write_text_atomic`)."""
    write_text_atomic(path, json.dumps(strict(payload), indent=2, allow_nan=False) + "\n")


def strict(value: Any) -> Any:
    """``value`` as plain JSON data (numpy scalars and arrays to Python numbers and lists)
    with every non-finite float replaced by None (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v) for v in value]
    if isinstance(value, (np.generic, np.ndarray)):
        return strict(value.tolist())
    return value


def write_text_atomic(path: Path, text: str) -> None:
    """Writes ``text`` to ``path`` atomically (:func:`write_bytes_atomic`)."""
    write_bytes_atomic(path, text.encode())


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` through a temporary file renamed over it: a sweep killed
    mid-write never leaves a truncated file behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide reports from the user's group
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> Path:
    """Lays out ``fig``, writes it to ``path`` as a 100 dpi PNG and closes it; returns ``path``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    savefig_atomic(fig, path, dpi=100)
    plt.close(fig)
    return path


def savefig_atomic(fig: Any, path: Path, **kwargs: Any) -> None:
    """``fig.savefig(path, **kwargs)`` through a temporary file renamed over ``path``."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lstrip(".") or "png", **kwargs)
    write_bytes_atomic(path, buffer.getvalue())
