"""The generated-code manifest: where it lives and how its source hash is computed.

Shared by the code generator (which writes it) and the loader (which checks it).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path

#: Repository root (the package is installed in editable mode from a checkout).
ROOT = Path(__file__).resolve().parents[2]
MANIFEST_NAME = "manifest.json"
LIBRARY_NAME = "libbiped_model.so"


def generated_dir() -> Path:
    """Folder of the emitted C, the library and the manifest (``$BIPED_GENERATED`` overrides)."""
    return Path(os.environ.get("BIPED_GENERATED", ROOT / "generated"))


def hash_sources(root: Path, rel_paths: Iterable[str]) -> str:
    """sha256 over the named files' paths and contents, in the given order."""
    h = hashlib.sha256()
    for rel in rel_paths:
        h.update(rel.encode())
        h.update(b"\0")
        h.update((root / rel).read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def file_sha256(path: Path) -> str:
    """sha256 of one file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_manifest(folder: Path | None = None) -> dict | None:
    """The manifest as a dict, or None when it is missing or unreadable."""
    try:
        return json.loads(((folder or generated_dir()) / MANIFEST_NAME).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
