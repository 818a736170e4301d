"""Atomic file writes: a reader sees the old file or the new one, never a half-written one.

One policy for every writer in the project:

- the new content goes to a hidden temporary file beside the target (same folder, so ``os.replace`` is atomic),
  named ``.<name>.<pid>.<random>.tmp`` (``suffix`` replaces ``.tmp`` for tools that infer a format from the name);
- the temporary file is created with ``open``'s default mode, so the result is ``0o666 & ~umask`` (0644 under the
  usual umask 022), never ``mkstemp``'s 0600: the user's umask decides, as for any other file they create;
- the file is fsynced before the rename and the folder after it, so after a crash the target holds either the
  old or the new complete content (cheap next to the writes it protects: checkpoints every few seconds);
- on any error (including KeyboardInterrupt) the temporary file is removed and the target is untouched.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temp_path_for(path: str | os.PathLike[str], suffix: str = ".tmp") -> Path:
    """A fresh hidden name beside ``path`` (nothing is created)."""
    p = Path(path)
    return p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}{suffix}")


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def commit(tmp: str | os.PathLike[str], path: str | os.PathLike[str]) -> Path:
    """Move the finished temporary file ``tmp`` onto ``path`` durably (fsync file, replace, fsync folder)."""
    src, dst = Path(tmp), Path(path)
    fd = os.open(src, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(src, dst)
    _fsync_dir(dst.parent)
    return dst


@contextmanager
def atomic_target(path: str | os.PathLike[str], suffix: str = ".tmp") -> Iterator[Path]:
    """Yield an empty temporary path beside ``path`` for a producer that writes by name (``savefig``, a copy,
    an external tool); on normal exit it is committed onto ``path``, on an exception removed.

    The parent folder is created when missing. The temporary file already exists (empty, mode
    ``0o666 & ~umask``), so a producer that truncates and rewrites it keeps that mode."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path_for(target, suffix)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        commit(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: str | os.PathLike[str], data: bytes | str, *, encoding: str = "utf-8") -> Path:
    """Write ``data`` (bytes, or text encoded with ``encoding``, newlines untranslated) to ``path`` atomically."""
    blob = data.encode(encoding) if isinstance(data, str) else data
    with atomic_target(path) as tmp:
        with tmp.open("wb") as fh:
            fh.write(blob)
    return Path(path)
