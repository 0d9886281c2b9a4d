"""Output folders and files (waamopt/files.py): whole or nothing, one writer at a time, no leftovers of a
killed writer, the user's permissions (issue 15, items 4 and 9)."""

import os
import stat
import subprocess
import sys
import time

import pytest

from waamopt.errors import InvalidInput
from waamopt.files import atomic_directory, write_atomically


def _another(code: str, ready: str) -> subprocess.Popen:
    """Another process running `code`, which prints `ready` once it is at work; returns then."""
    process = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                               env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert process.stdout.readline().strip() == ready
    return process


def _writer(out, name: str, seconds: float) -> subprocess.Popen:
    """Another process writing `out` (a file `name` in it) for `seconds`; returns once it is writing."""
    return _another("import time; from waamopt.files import atomic_directory\n"
                    f"with atomic_directory({str(out)!r}) as tmp:\n"
                    f"    (tmp / {name!r}).write_text('x'); print('writing', flush=True); time.sleep({seconds})\n",
                    "writing")


def test_a_second_writer_of_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "plan"
    holder = _writer(out, "first.txt", 2)
    try:
        with pytest.raises(InvalidInput, match="another waamopt is writing"):
            with atomic_directory(out, force=True) as tmp:
                (tmp / "second.txt").write_text("second")
    finally:
        assert holder.wait(timeout=30) == 0
    assert sorted(p.name for p in out.iterdir()) == ["first.txt"]  # the first writer's, not replaced
    with pytest.raises(InvalidInput, match="not empty"):  # after it: the usual rule
        with atomic_directory(out):
            pass
    assert not list(tmp_path.glob(".plan.lock"))


def test_the_leftovers_of_a_killed_writer_are_removed_by_the_next(tmp_path):
    out = tmp_path / "plan"
    killed = _writer(out, "half.txt", 60)
    killed.kill()
    killed.wait(timeout=30)
    assert list(tmp_path.glob(".plan.partial-*"))  # what a kill leaves
    with atomic_directory(out) as tmp:
        (tmp / "whole.txt").write_text("whole")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan"]  # no hidden partial folder, no lock file
    assert (out / "whole.txt").read_text() == "whole"


def test_folders_and_files_get_the_users_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_directory(tmp_path / "plan") as tmp:
            (tmp / "jobs").mkdir()
        write_atomically(tmp_path / "plan" / "summary.json", "{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "plan").stat().st_mode) == 0o755  # (mkdtemp's 0o700 before)
    assert stat.S_IMODE((tmp_path / "plan" / "summary.json").stat().st_mode) == 0o644  # (mkstemp's 0o600)


def _holder(lock, seconds: float) -> subprocess.Popen:
    """Another process holding `exclusive(lock)` for `seconds`; returns once it holds it."""
    return _another("import time; from waamopt.files import exclusive\n"
                    f"with exclusive({str(lock)!r}, 'busy'):\n"
                    f"    print('holding', flush=True); time.sleep({seconds})\n", "holding")


def test_an_exclusive_lock_refuses_or_waits_and_leaves_no_file(tmp_path):
    from waamopt.files import exclusive

    lock = tmp_path / ".lock"
    holder = _holder(lock, 1.5)
    try:
        with pytest.raises(InvalidInput, match="^busy here$"):
            with exclusive(lock, "busy here", wait=0.2):
                pass
        start = time.monotonic()
        with exclusive(lock, "busy", wait=30):  # waits for the holder to let go
            assert time.monotonic() - start > 0.8 and lock.exists()
    finally:
        holder.wait(timeout=30)
    assert not lock.exists()


def test_the_lock_of_a_killed_holder_is_taken_over(tmp_path):
    from waamopt.files import exclusive

    lock = tmp_path / ".lock"
    killed = _holder(lock, 60)
    killed.kill()
    killed.wait(timeout=30)
    assert lock.exists()  # what a kill -9 leaves: a file, no longer locked
    with exclusive(lock, "busy"):
        pass
    assert not lock.exists()


def test_an_interrupt_inside_interrupts_held_waits_for_the_block(monkeypatch):
    from waamopt import errors

    monkeypatch.setattr(errors, "_INTERRUPTED", 0)
    done = []
    with pytest.raises(KeyboardInterrupt):
        with errors.interrupts_held():
            errors.on_interrupt(15)  # SIGTERM, as the CLI's handler gets it
            done.append("after the signal")
    assert done == ["after the signal"] and errors.interrupt_signal() == 15
    with pytest.raises(KeyboardInterrupt):  # outside a held block it raises at once
        errors.on_interrupt(2)
