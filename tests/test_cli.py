import json
import re
import subprocess
import sys

import pytest
import yaml

from waamopt.cli import main
from waamopt.resources import data_path


def test_cell_summary_text(capsys):
    assert main(["cell"]) == 0
    out = capsys.readouterr().out
    assert "R1" in out and "MA2010" in out and "S1.tcp" in out
    assert "home pose: collision-free" in out


def test_cell_summary_json(capsys):
    assert main(["cell", str(data_path("cell", "rpi_testbed.yaml")), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_joints"] == 14
    assert [g["name"] for g in summary["groups"]] == ["R1", "R2", "S1"]
    r1_s = summary["groups"][0]["axes"][0]
    assert (r1_s["lower_deg"], r1_s["upper_deg"], r1_s["max_vel_deg_s"]) == (-180.0, 180.0, 197.0)
    from waamopt.cell import load_cell

    cell = load_cell()
    torch = summary["tools"]["R1.torch"]
    assert torch["home_position_mm"] == (cell.pose(cell.home, "R1.torch")[:3, 3] * 1e3).round(3).tolist()
    assert summary["home_check"]["collides"] is False and summary["home_check"]["min_distance_mm"] > 0


def test_bad_cell_file_exits_2_with_the_key(tmp_path, capsys):
    data = yaml.safe_load(data_path("cell", "rpi_testbed.yaml").read_text())
    data["groups"][0]["joints"][0]["axis"] = [1, 1, 0]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["cell", str(path)]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "groups[0].joints[0].axis" in err and "unit vector" in err


def test_colliding_home_exits_1(tmp_path, capsys):
    data = yaml.safe_load(data_path("cell", "rpi_testbed.yaml").read_text())
    data["groups"][0]["home_deg"] = [-20.8, 50.5, 28.7, 23.8, -67.7, -93.1]  # torch in the build plate
    path = tmp_path / "colliding.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["cell", str(path)]) == 1
    assert "COLLISION" in capsys.readouterr().out


def test_installed_command_runs():
    done = subprocess.run([sys.executable, "-m", "waamopt.cli", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "cell" in done.stdout
    done = subprocess.run([sys.executable, "-m", "waamopt.cli", "cell", "/no/such.yaml"], capture_output=True, text=True)
    assert done.returncode == 2 and "cannot read" in done.stderr


def _no_planning(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("planned before the output was checked")

    monkeypatch.setattr("waamopt.plan.plan_part", refuse)


def test_plan_and_simulate_check_their_output_before_any_planning(tmp_path, monkeypatch, capsys):
    """--out a file, a non-empty folder, an unwritable place, or a sample period outside 1 ms - 1 s is refused
    in seconds, not after minutes of planning (issue 15, item 6)."""
    _no_planning(monkeypatch)
    afile = tmp_path / "a_file"
    afile.write_text("x")
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("x")
    cases = [(["plan", "wall_er4043", "--out", str(afile)], "is not a folder"),
             (["plan", "wall_er4043", "--out", str(full)], "not empty"),
             (["plan", "wall_er4043", "--out", str(afile / "plan")], "cannot write here"),
             (["plan", "wall_er4043", "--out", str(tmp_path / "p"), "--sample-period", "1e-6"], "sample period"),
             (["plan", "wall_er4043", "--out", str(tmp_path / "p"), "--sample-period", "nan"], "sample period"),
             (["simulate", "wall_er4043", "--out", str(afile)], "is not a folder"),
             (["simulate", "wall_er4043", "--out", str(afile / "sim")], "cannot write here")]
    for args, message in cases:
        assert main(args) == 2, args
        assert message in capsys.readouterr().err, args
    assert afile.read_text() == "x" and sorted(p.name for p in full.iterdir()) == ["keep.txt"]


def test_simulate_resume_refuses_a_plan_folder(tmp_path, monkeypatch, capsys):
    """`simulate --resume --out PLAN_DIR` replaced the plan's summary.json, after which `update` failed."""
    _no_planning(monkeypatch)
    plan = tmp_path / "plan"
    plan.mkdir()
    summary = json.dumps({"problem": "wall_er4043", "steps": [], "mode": "stepwise"})
    (plan / "summary.json").write_text(summary)
    assert main(["simulate", "wall_er4043", "--out", str(plan), "--resume"]) == 2
    assert "not the folder of a `waamopt simulate` run" in capsys.readouterr().err
    assert (plan / "summary.json").read_text() == summary


@pytest.mark.slow
def test_ctrl_c_while_planning_exits_130_and_leaves_nothing(tmp_path):
    """CasADi swallows a SIGINT inside an IPOPT solve (planning went on and wrote its folder); a Ctrl-C at
    any moment ends `waamopt plan` with exit code 130 and no output (issue 15, item 7)."""
    import signal
    import time

    out = tmp_path / "plan"
    for delay in (1.5, 4.0):
        process = subprocess.Popen([sys.executable, "-m", "waamopt.cli", "plan", "blade_er4043", "--out", str(out),
                                    "--quiet"], stderr=subprocess.PIPE, text=True)
        time.sleep(delay)
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=60) == 130, process.stderr.read()
        assert "interrupted" in process.stderr.read()
        assert list(tmp_path.iterdir()) == []  # no folder, no hidden partial one, no lock


def test_plan_json_and_verbose(tmp_path, capsys):
    """`plan --json` prints the summary a script reads (the same figures as summary.json); `-v` says what is
    being done on stderr (issue 15, item 13)."""
    from planning import fast_problem

    problem = fast_problem(tmp_path, max_layers=2)
    out = tmp_path / "plan"
    assert main(["-v", "plan", str(problem), "--out", str(out), "--quiet", "--json", "--no-view", "--no-plots"]) == 0
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    written = json.loads((out / "summary.json").read_text())
    for key in ("problem", "layers", "cycle_time_s", "min_collision_distance_mm", "min_joint_limit_margin_deg"):
        assert printed[key] == written[key], key
    assert printed["out"] == str(out)
    assert "layer 0 planned" in captured.err and "layer 1 planned" in captured.err


def test_the_readme_front_page_is_short_and_has_what_ci_runs():
    """The README a new user reads: under 150 lines, the install and test commands CI runs, the main
    commands, links to the rest; no path of a particular machine in it or in parts/README.md (issue 15)."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    readme = (root / "README.md").read_text()
    assert len(readme.splitlines()) < 150
    assert 'pip install ".[test]" && python -m pytest -q' in readme and "-m \"not slow\"" in readme
    for command in ("waamopt plan", "waamopt validate", "waamopt simulate", "waamopt update", "waamopt bench"):
        assert command in readme, command
    for page in ("docs/usage.md", "docs/results.md", "parts/README.md"):
        assert page in readme and (root / page).is_file(), page
    for text in (readme, (root / "parts" / "README.md").read_text()):
        assert not re.search(r"(/work/|/home/\w+|/root/|C:\\\\Users)", text)


# ----- issue 25: first contact -----

def test_bundled_names_wherever_a_file_is_taken(capsys):
    """`waamopt cell rpi_testbed` read a file of that name in the working folder; every kind of file is
    resolved the same way (resources.resolve_file), and an unknown name lists the bundled ones."""
    from waamopt.part import load_part
    from waamopt.problem import load_problem
    from waamopt.resources import bundled_names
    from waamopt.scenario import load_scenario

    assert main(["cell", "rpi_testbed_weld_only"]) == 0
    assert capsys.readouterr().out.startswith("cell rpi_testbed_weld_only  (")
    assert load_problem("wall_er4043").source == data_path("problems", "wall_er4043.yaml")
    assert load_part("wall").name == load_part(data_path("parts", "wall.yaml")).name
    assert load_scenario("steel").name == "steel"
    assert bundled_names("cell") == ["rpi_testbed", "rpi_testbed_multiturn", "rpi_testbed_weld_only"]
    assert "aluminium" in bundled_names("scenario") and "wall" in bundled_names("part")
    assert main(["plan", "nosuch", "--out", "nowhere"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("waamopt: error: nosuch: ") and ", ".join(bundled_names("problem")) in err


def test_a_closed_pipe_ends_quietly():
    """`waamopt cell --json | head -1` ended in a BrokenPipeError traceback."""
    process = subprocess.Popen([sys.executable, "-m", "waamopt.cli", "cell", "--json"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE)
    process.stdout.close()  # the reader goes away before anything is written
    err = process.stderr.read().decode()
    assert process.wait(timeout=120) == 141 and err == ""  # 128 + SIGPIPE, as a shell reports it


def test_progress_bars_only_on_a_terminal(capsys, monkeypatch):
    """A progress bar written into a log file or a pipe is noise (tqdm redraws it at every step)."""
    from waamopt.bench.runner import progress_bar
    from waamopt.cli import _Progress

    bar = _Progress("planning layers", quiet=False)
    bar.update_to(1, 3)
    bar.close()
    update, close = progress_bar(quiet=False)
    update(1, 3, {"key": "a", "status": "ok"})
    close()
    assert capsys.readouterr().err == ""  # (stderr is captured here: not a terminal)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    bar = _Progress("planning layers", quiet=False)
    bar.update_to(1, 3)
    bar.close()
    assert "planning layers" in capsys.readouterr().err
