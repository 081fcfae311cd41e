"""Writing outputs: atomic files and folders with the usual permissions, JSON-safe values.

Every file the project writes goes through here, so that a reader sees the old or the new
content, never half of it, and every output is readable like any other file (mode 0666 or
0777 minus the umask, not the 0600/0700 of ``tempfile``).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def umask() -> int:
    """The process's current umask (read without changing it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, mode 0666 minus the umask."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~umask())  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_folder_atomic(folder: str | Path, fill: Callable[[Path], None],
                        keep_existing: bool = True) -> Path:
    """Build ``folder`` beside itself with ``fill(tmp)`` and rename it into place.

    With ``keep_existing`` the files of an existing folder that ``fill`` did not write (e.g.
    figures) are carried over. Mode 0777 minus the umask."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}."))
    os.chmod(tmp, 0o777 & ~umask())  # mkdtemp makes 0700
    try:
        fill(tmp)
        if folder.exists():
            if keep_existing:
                for p in folder.iterdir():
                    if not (tmp / p.name).exists():
                        os.replace(p, tmp / p.name)
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def json_clean(x: Any) -> Any:
    """JSON-safe copy: numpy scalars and arrays to Python, tuples to lists, non-finite floats
    to None."""
    if isinstance(x, dict):
        return {k: json_clean(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return json_clean(x.tolist())
    if isinstance(x, list | tuple):
        return [json_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def check_output_dir(path: str | Path, key: str = "--out") -> Path:
    """Refuse, before any work, an output folder that cannot be written: an existing file, or
    a place without write permission. Raises ``ValueError`` naming ``key``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{key}: {path} exists and is not a folder; name a folder")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{key}: {probe} is not a folder, so {path} cannot be made")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{key}: {probe} is not writable; choose another folder")
    return path
