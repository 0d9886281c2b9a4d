"""A corpus of bad input as a new user makes it: every case ends with exit code 2, a message naming the file
and the key (or the line), no traceback, and nothing left behind (issue 15)."""

import re
from pathlib import Path

import pytest
import yaml

from waamopt.cli import main
from waamopt.resources import data_path

CELL = data_path("cell", "rpi_testbed.yaml")
PART = data_path("parts", "wall.yaml")
PROBLEM = data_path("problems", "wall_er4043.yaml")


def _cell(folder: Path, edit) -> Path:
    data = yaml.safe_load(CELL.read_text())
    edit(data)
    path = folder / "cell.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _joint(data, group, k):
    return next(g for g in data["groups"] if g["name"] == group)["joints"][k]


def _problem(folder: Path, part_changes=None, problem_changes=None) -> Path:
    part = yaml.safe_load(PART.read_text())
    part["mesh"] = str(PART.parent / part["mesh"])
    part.update(part_changes or {})
    (folder / "part.yaml").write_text(yaml.safe_dump(part))
    problem = yaml.safe_load(PROBLEM.read_text())
    problem["part"] = str(folder / "part.yaml")
    problem.update(problem_changes or {})
    (folder / "problem.yaml").write_text(yaml.safe_dump(problem))
    return folder / "problem.yaml"


def _plan_args(folder, **changes):
    return ["plan", str(_problem(folder, changes)), "--out", str(folder / "out"), "--quiet"]


CASES = {
    # cell files: NaN and inf pass range checks unless refused
    "cell: infinite joint speed": (lambda f: ["cell", str(_cell(f, lambda d: _joint(d, "S1", 0).update(max_vel_deg_s=float("inf"))))],
                                   r"cell\.yaml: groups\[2\]\.joints\[0\]\.max_vel_deg_s"),
    "cell: NaN axis": (lambda f: ["cell", str(_cell(f, lambda d: _joint(d, "R1", 1).update(axis=[0, float("nan"), 1])))],
                       r"cell\.yaml: groups\[0\]\.joints\[1\]\.axis"),
    "cell: NaN limit": (lambda f: ["cell", str(_cell(f, lambda d: _joint(d, "R1", 5).update(upper_deg=float("nan"))))],
                        r"cell\.yaml: groups\[0\]\.joints\[5\]\.upper_deg"),
    "cell: NaN base pose": (lambda f: ["cell", str(_cell(f, lambda d: d["groups"][1]["base"].update(translation_mm=[float("nan"), 0, 0])))],
                            r"cell\.yaml: groups\[1\]\.base\.translation_mm"),
    "validate --cell with NaN limits": (lambda f: ["validate", str(f / "X.JBI"), "--cell",
                                                   str(_cell(f, lambda d: _joint(d, "R1", 0).update(lower_deg=float("nan"))))],
                                        r"cell\.yaml: groups\[0\]\.joints\[0\]\.lower_deg"),
    # part files: values outside a wire-arc process, NaN, unknown names
    "part: bead 0.01 mm": (lambda f: _plan_args(f, bead_width_mm=0.01), r"part\.yaml: bead_width_mm"),
    "part: bead 1000 mm": (lambda f: _plan_args(f, bead_width_mm=1000), r"part\.yaml: bead_width_mm"),
    "part: spacing 1e-5 mm": (lambda f: _plan_args(f, point_spacing_mm=1e-5), r"part\.yaml: point_spacing_mm"),
    "part: layer 50 mm": (lambda f: _plan_args(f, layer_height_mm=50), r"part\.yaml: layer_height_mm"),
    "part: infinite feed": (lambda f: _plan_args(f, feed_ipm=float("inf")), r"part\.yaml: feed_ipm"),
    "part: NaN yaw": (lambda f: _plan_args(f, placement={"yaw_deg": float("nan")}), r"part\.yaml: placement\.yaw_deg"),
    "part: NaN offset": (lambda f: _plan_args(f, placement={"offset_mm": [float("nan"), 0]}), r"part\.yaml: placement\.offset_mm"),
    "part: unknown material": (lambda f: _plan_args(f, material="ER9999"), r"part\.yaml: material / feed_ipm: unknown material 'ER9999'"),
    "part: mesh in metres": (lambda f: _plan_args(f, mesh_units="m"), r"mesh_units"),
    "part: misspelt key": (lambda f: _plan_args(f, layer_hieght_mm=2.0), r"part\.yaml: layer_hieght_mm"),
    # command-line values checked before any work
    "plan: sample period 1 us": (lambda f: ["plan", "wall_er4043", "--out", str(f / "out"), "--sample-period", "1e-6"],
                                 r"sample period 1e-06 s"),
    "plan: --out is a file": (lambda f: ["plan", "wall_er4043", "--out", str(_file(f)), "--quiet"], r"is not a folder"),
    "simulate: --out is a file": (lambda f: ["simulate", "wall_er4043", "--out", str(_file(f)), "--quiet"], r"is not a folder"),
    "bench: scheduler without a port": (lambda f: ["bench", "wall_er4043", "--out", str(f / "bench"), "--scheduler", "localhost",
                                                   "--quiet"], r"Dask scheduler 'localhost'.*tcp://HOST:PORT"),
    # the runtime step on a real cell
    "update: no plan folder": (lambda f: ["update", str(_file(f, "scan.npz")), "--plan", str(f / "missing")],
                               r"missing: not a plan folder"),
    "update: half-written summary": (lambda f: ["update", str(_file(f, "scan.npz")), "--plan", str(_half_plan(f))],
                                     r"summary\.json: not a readable plan summary"),
}


def _file(folder: Path, name: str = "a_file") -> Path:
    path = folder / name
    path.write_text("not what was asked for")
    return path


def _half_plan(folder: Path) -> Path:
    plan = folder / "plan"
    plan.mkdir()
    (plan / "summary.json").write_text('{"problem": "wall_er4043", "steps": [')  # cut while being written
    return plan


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_refused_naming_what_and_where(name, tmp_path, capsys):
    build, message = CASES[name]
    args = build(tmp_path)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")}
    assert main(args) == 2, name
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("waamopt: "), err
    assert re.search(message, err), err
    after = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")}
    assert after == before, f"{name}: left {sorted(set(after) - set(before))}"  # nothing written or changed
