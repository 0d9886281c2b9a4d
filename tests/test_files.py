"""Output folders and files (waamopt/files.py): whole or nothing, one writer at a time, no leftovers of a
killed writer, the user's permissions (issue 15, items 4 and 9)."""

import os
import stat
import subprocess
import sys

import pytest

from waamopt.errors import InvalidInput
from waamopt.files import atomic_directory, write_atomically


def test_a_second_writer_of_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "plan"
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from waamopt.files import atomic_directory\n"
        f"with atomic_directory({str(out)!r}) as tmp:\n"
        "    (tmp / 'first.txt').write_text('first'); print('writing', flush=True); time.sleep(2)\n")],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        assert holder.stdout.readline().strip() == "writing"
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
    killed = subprocess.Popen([sys.executable, "-c", (
        "import os, time; from waamopt.files import atomic_directory\n"
        f"with atomic_directory({str(out)!r}) as tmp:\n"
        "    (tmp / 'half.txt').write_text('half'); print('writing', flush=True); time.sleep(60)\n")],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert killed.stdout.readline().strip() == "writing"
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
