"""Files written whole or not at all, and their hashes: every file the project writes goes through here."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

#: permissions of the files written (rw-r--r--, less the process's umask): results are for sharing
MODE = 0o644
#: the temporary files of writes in progress (``cli`` removes them if the process is interrupted)
IN_PROGRESS: set[str] = set()


def atomic_write(path, write: Callable) -> None:
    """Write ``path`` through ``write(binary file)`` into a temporary file beside it, then rename it into
    place: a reader sees the old file or the new one, never a part; an error (Ctrl-C included) leaves the
    old file as it was and no temporary file behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    IN_PROGRESS.add(tmp)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)  # the process's umask can only be read by setting it: put it back
        os.umask(umask)
        os.chmod(tmp, MODE & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        IN_PROGRESS.discard(tmp)


def write_json(path, obj) -> None:
    """``obj`` as indented JSON, atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda f: f.write(json.dumps(obj, indent=2).encode()))


def write_text(path, text: str) -> None:
    """``text`` (UTF-8), atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda f: f.write(text.encode()))


def sha256(path) -> str:
    """The hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_output_file(path, field: str) -> Path:
    """``path`` as a file to be written later: a ValueError naming ``field`` now, before any work, if it is
    a folder, or its parent is a file or not writable."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{field} = {str(path)!r} is a folder; give a file path")
    return _check_writable(path, path.parent, field)


def check_output_dir(path, field: str) -> Path:
    """``path`` as a folder to be written later: a ValueError naming ``field`` now, before any work, if it
    is a file, or the nearest existing folder above it is not writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{field} = {str(path)!r} is a file; give a folder")
    return _check_writable(path, path, field)


def _check_writable(path: Path, folder: Path, field: str) -> Path:
    """``path``, if the nearest existing of ``folder`` and the folders above it is a writable folder."""
    parent = next((p for p in [folder, *folder.parents] if p.exists()), Path("."))
    if not parent.is_dir():
        raise ValueError(f"{field} = {str(path)!r}: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"{field} = {str(path)!r}: {str(parent)!r} is not writable")
    return path
