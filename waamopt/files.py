"""Files and folders that appear whole or not at all: everything waamopt writes goes through here."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional, Union

from .errors import InvalidInput


def _temporary(parent: Path, make, target: Path):
    try:
        parent.mkdir(parents=True, exist_ok=True)
        return make()
    except OSError as exc:
        raise InvalidInput(f"{target}: cannot write here: {exc.strerror or exc}") from None


@contextmanager
def atomic_file(path: Union[str, Path], mode: Optional[int] = None) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same suffix) to write to; on success it replaces `path` (with
    permission bits `mode` if given), on failure it is removed and an existing `path` is left as it was."""
    path = Path(path)
    fd, name = _temporary(path.parent, lambda: tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.",
                                                                 suffix=path.suffix or ".tmp"), path)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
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


@contextmanager
def atomic_directory(out: Union[str, Path], force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside `out`; on success it replaces `out`, on failure it is removed.

    An existing non-empty `out` is refused unless force=True (then it is replaced only once the new one is
    complete)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InvalidInput(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise InvalidInput(f"{out}: folder exists and is not empty (use --force to replace it)")
    parent = out.resolve().parent
    tmp = Path(_temporary(parent, lambda: tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=parent), out))
    try:
        yield tmp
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
