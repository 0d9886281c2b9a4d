"""Output folders and files (waamopt/files.py): whole or nothing, one writer at a time, no leftovers of a
killed writer, the user's permissions (issue 15, items 4 and 9)."""

import os
import stat
import subprocess
import sys

import pytest

from waamopt.errors import InvalidInput
from waamopt.files import atomic_directory, write_atomically


def _writer(out, name: str, seconds: float) -> subprocess.Popen:
    """Another process writing `out` (a file `name` in it) for `seconds`; returns once it is writing."""
    process = subprocess.Popen([sys.executable, "-c", (
        "import time; from waamopt.files import atomic_directory\n"
        f"with atomic_directory({str(out)!r}) as tmp:\n"
        f"    (tmp / {name!r}).write_text('x'); print('writing', flush=True); time.sleep({seconds})\n")],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert process.stdout.readline().strip() == "writing"
    return process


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
