"""Files and folders that appear whole or not at all: everything waamopt writes goes through here.

A folder is written into a hidden temporary one beside it and renamed into place, under an exclusive lock
(`.NAME.lock` beside it, `exclusive`) so that a second writer of the same folder is refused instead of
replacing the first one's output; temporary folders that a killed writer left behind are removed by the next
writer. A Ctrl-C or SIGTERM during the renames is held until they are done. Files and folders get the
permissions of the user's umask (the temporary ones start private)."""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional, Union

from .errors import InvalidInput, interrupts_held

LOCK_POLL_S = 0.05  # how often a waiting `exclusive` tries again


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_mode(folder: bool = False) -> int:
    """Permission bits a new file (or folder) gets from the user's umask: 0o666 (0o777) minus it."""
    return (0o777 if folder else 0o666) & ~_umask()


def _temporary(parent: Path, make, target: Path):
    try:
        parent.mkdir(parents=True, exist_ok=True)
        return make()
    except OSError as exc:
        raise InvalidInput(f"{target}: cannot write here: {exc.strerror or exc}") from None


@contextmanager
def atomic_file(path: Union[str, Path], mode: Optional[int] = None) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same suffix) to write to; on success it replaces `path` (with
    permission bits `mode`, by default the umask's), on failure it is removed and an existing `path` is left
    as it was."""
    path = Path(path)
    fd, name = _temporary(path.parent, lambda: tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.",
                                                                 suffix=path.suffix or ".tmp"), path)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, default_mode() if mode is None else mode)
        try:
            os.replace(tmp, path)
        except (IsADirectoryError, NotADirectoryError, PermissionError) as exc:  # a path that cannot be a file
            raise InvalidInput(f"{path}: cannot write: {exc.strerror or exc}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomically(path: Union[str, Path], data: Union[bytes, str], mode: Optional[int] = None) -> Path:
    """Write bytes (or text, UTF-8) to path whole or not at all (see atomic_file)."""
    if not isinstance(data, (bytes, str)):
        raise TypeError(f"write_atomically takes bytes or str, got {type(data).__name__}")
    with atomic_file(path, mode) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data.encode("utf-8") if isinstance(data, str) else data)
            handle.flush()
            os.fsync(handle.fileno())
    return Path(path)


def check_output_folder(out: Union[str, Path], force: bool = False, keep: bool = False) -> Path:
    """Refuse, before any work, an output folder that cannot be written (InvalidInput naming it): a file in
    its place, a non-empty folder without `force` (or `keep`: its content is continued), a place where no
    folder can be made."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InvalidInput(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (force or keep):
        raise InvalidInput(f"{out}: folder exists and is not empty (use --force to replace it)")
    _check_writable_place(out, out)
    return out


def check_output_file(path: Union[str, Path]) -> Path:
    """Refuse, before any work, a file that cannot be written (InvalidInput naming it): a folder in its place,
    or a place where it cannot be made."""
    path = Path(path)
    if path.is_dir():
        raise InvalidInput(f"{path}: is a folder, not a file")
    _check_writable_place(path.parent, path)  # (the file is written beside itself and moved into place)
    return path


def _check_writable_place(folder: Path, named: Path) -> None:
    """InvalidInput naming `named` unless `folder` is, or can be made in, a writable folder."""
    existing = next(p for p in [folder, *folder.absolute().parents] if p.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise InvalidInput(f"{named}: cannot write here ({existing} is not a writable folder)")


@contextmanager
def exclusive(lock_file: Union[str, Path], busy: str, wait: float = 0.0) -> Iterator[None]:
    """Hold an exclusive lock on `lock_file` (created, and removed again when released) for the block:
    waiting up to `wait` s for another process that holds it, then InvalidInput(busy). A lock of a killed
    process is free (the system releases it with the process); a lock file left by one is taken over.
    (The file is removed while still locked, and a lock taken on a file that is no longer in its place is
    taken again, so that two processes never both hold it.)"""
    lock_file = Path(lock_file)
    deadline = time.monotonic() + wait
    while True:
        try:
            fd = os.open(lock_file, os.O_RDWR | os.O_CREAT, default_mode())
        except OSError as exc:
            raise InvalidInput(f"{lock_file.parent}: cannot write here: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise InvalidInput(f"{lock_file}: cannot lock: {exc.strerror or exc}") from None
            if time.monotonic() >= deadline:
                raise InvalidInput(busy) from None
            time.sleep(LOCK_POLL_S)
            continue
        try:
            same = os.fstat(fd).st_ino == os.stat(lock_file).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder before us removed it: lock the one in its place
    try:
        yield
    finally:
        lock_file.unlink(missing_ok=True)
        os.close(fd)


@contextmanager
def atomic_directory(out: Union[str, Path], force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside `out`; on success it replaces `out`, on failure it is removed.

    An existing non-empty `out` is refused unless force=True (then it is replaced only once the new one is
    complete). Another process writing `out` at the same time is refused (InvalidInput); the temporary
    folders of writers of `out` that died are removed first."""
    out = check_output_folder(out, force)
    parent = out.resolve().parent
    _temporary(parent, lambda: None, out)
    with exclusive(parent / f".{out.name}.lock", f"{out}: another waamopt is writing this folder now; wait for it to "
                   "finish or choose another folder"):
        check_output_folder(out, force)  # again under the lock: another writer may have finished meanwhile
        for stale in [*parent.glob(f".{out.name}.partial-*"), *parent.glob(f".{out.name}.old-*")]:
            shutil.rmtree(stale, ignore_errors=True)  # we hold the lock: their writers are gone
        tmp = Path(_temporary(parent, lambda: tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=parent), out))
        try:
            yield tmp
            with interrupts_held():  # the old folder is never gone without the new one in its place
                os.chmod(tmp, default_mode(folder=True))  # (mkdtemp made it private)
                if out.exists():
                    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=parent))
                    os.replace(out, old / out.name)
                    os.replace(tmp, out)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
