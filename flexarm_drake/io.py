"""Atomic file output: every result is written to a temporary file beside its target,
flushed, then renamed over it, so a reader never sees a half-written file. Arrays are
saved as ``.npz`` of plain numeric or string arrays (loaded with ``allow_pickle=False``).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:  # matplotlib is imported by the callers that plot
    from matplotlib.figure import Figure

StrPath = str | os.PathLike[str]


def write_bytes_atomic(path: StrPath, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + rename); return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp creates the file private (0600); give it the usual mode for new files.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise
    return path


def write_text_atomic(path: StrPath, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: StrPath, data: object) -> Path:
    """Write ``data`` as indented JSON to ``path`` atomically."""
    return write_text_atomic(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def save_npz_atomic(path: StrPath, **arrays: ArrayLike) -> Path:
    """Save arrays to a compressed ``.npz`` at ``path`` atomically."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)  # type: ignore[arg-type]  # (its stub: a bool)
    return write_bytes_atomic(path, buffer.getvalue())


def save_figure_atomic(figure: Figure, path: StrPath, **savefig_kwargs: Any) -> Path:
    """Render a matplotlib figure to ``path`` (format from the suffix) atomically."""
    path = Path(path)
    buffer = io.BytesIO()
    options = {"dpi": 120, "bbox_inches": "tight", **savefig_kwargs}
    figure.savefig(buffer, format=path.suffix.lstrip(".") or "png", **options)
    return write_bytes_atomic(path, buffer.getvalue())
