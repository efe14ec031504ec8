"""Atomic file writes: a reader sees the old file or the complete new one, never a part.

The data goes to a temporary file in the destination's directory (so that ``os.replace`` is a
rename within one filesystem), is flushed and fsynced, renamed over the destination, and then
the directory is fsynced so that the rename itself survives a crash. On any failure the
temporary file is removed and the destination is left as it was.

Without ``overwrite`` an existing destination is refused (``FileExistsError``) before anything
is written; the final check and the rename are not one atomic step, so two writers racing for
the same new path can still both succeed (the last one wins).
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import time
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import IO, Any

TEMP_SUFFIX = '.tmp'

# mkstemp creates files readable by the owner only; give the result the usual permissions.
_UMASK = os.umask(0o022)
os.umask(_UMASK)
FILE_MODE = 0o666 & ~_UMASK


def fsync_dir(directory: Path) -> None:
    """fsync a directory, so that a rename or a new file in it survives a power loss.
    Directories cannot be opened for fsync on every platform (e.g. Windows): best effort."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _refuse_existing(path: Path, overwrite: bool) -> None:
    if not overwrite and os.path.lexists(path):
        msg = f'{path} already exists; pass overwrite=True to replace it'
        raise FileExistsError(msg)


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike[str], mode: str = 'wb', overwrite: bool = False
) -> Iterator[IO[Any]]:
    """Yield a handle on a temporary file that replaces ``path`` when the block succeeds.

    ``mode`` must be a write mode without ``'+'`` or ``'a'``: ``'wb'`` (default) or ``'w'``
    (text, UTF-8). If the block raises, the temporary file is removed and the exception
    propagates; ``path`` is untouched.
    """
    if mode not in ('wb', 'w'):
        msg = f"atomic_open mode must be 'wb' or 'w', got {mode!r}"
        raise ValueError(msg)
    dest = Path(path)
    _refuse_existing(dest, overwrite)
    directory = dest.parent if str(dest.parent) else Path('.')
    fd, tmp_name = tempfile.mkstemp(prefix=f'.{dest.name}.', suffix=TEMP_SUFFIX, dir=directory)
    tmp = Path(tmp_name)
    try:
        if hasattr(os, 'fchmod'):
            os.fchmod(fd, FILE_MODE)
        if mode == 'wb':
            handle: IO[Any] = os.fdopen(fd, 'wb')
        else:
            handle = os.fdopen(fd, 'w', encoding='utf-8', newline='')
    except BaseException:
        os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    try:
        with handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        _refuse_existing(dest, overwrite)
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(directory)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, overwrite: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (see the module docstring)."""
    with atomic_open(path, 'wb', overwrite=overwrite) as handle:
        handle.write(data)


# The temporary files atomic_open makes: '.<name>.<8 random characters>.tmp' (mkstemp).
_TEMP_NAME = re.compile(r'^\.(?P<dest>.+)\.[a-z0-9_]{8}' + re.escape(TEMP_SUFFIX) + r'$')


def is_our_temp(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is named like a temporary file of :func:`atomic_open`."""
    return bool(_TEMP_NAME.match(Path(path).name))


def remove_stale_temps(directory: str | os.PathLike[str], *, min_age_s: float = 60.0,
                       names: Collection[str] | None = None) -> list[Path]:
    """Remove the temporary files an interrupted :func:`atomic_open` left in ``directory``.

    Only files named as ours (:func:`is_our_temp`), directly in ``directory`` (not below it),
    and not modified for ``min_age_s`` seconds: a write of another process still in progress
    keeps its file. With ``names``, only the temporary files of those destinations (e.g.
    ``{'annotations.json'}``: a directory other programs write into too). Returns the paths
    removed; a file that vanishes or cannot be removed meanwhile is skipped. A missing
    directory has none.
    """
    root = Path(directory)
    try:
        entries = list(os.scandir(root))
    except (FileNotFoundError, NotADirectoryError):
        return []
    now = time.time()
    removed: list[Path] = []
    for entry in entries:
        match = _TEMP_NAME.match(entry.name)
        if match is None or (names is not None and match.group('dest') not in names):
            continue
        try:
            if not entry.is_file(follow_symlinks=False):
                continue
            if now - entry.stat(follow_symlinks=False).st_mtime < min_age_s:
                continue
            os.unlink(entry.path)
        except OSError:
            continue
        removed.append(root / entry.name)
    return removed
