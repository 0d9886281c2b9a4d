"""A corpus of bad input as a new user makes it: every case ends with exit code 2 (1 for a job file read whole
with problems), a message naming the file and the key (or the line), no traceback, and nothing left behind
(issue 15)."""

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


CASES.update({
    # files that are not what they claim, missing, or broken
    "plan: no such problem file": (lambda f: ["plan", str(f / "nope.yaml"), "--out", str(f / "out")], r"nope\.yaml"),
    "plan: problem YAML broken": (lambda f: ["plan", str(_file(f, "broken.yaml", "name: [unclosed")), "--out", str(f / "out")],
                                  r"broken\.yaml"),
    "plan: problem with an unknown key": (lambda f: ["plan", str(_problem(f, problem_changes={"planing": {}})), "--out",
                                                     str(f / "out"), "--quiet"], r"problem\.yaml: planing"),
    "plan: problem names a missing cell": (lambda f: ["plan", str(_problem(f, problem_changes={"cell": str(f / "nocell.yaml")})),
                                                      "--out", str(f / "out"), "--quiet"], r"nocell\.yaml"),
    "plan: part names a missing mesh": (lambda f: _plan_args(f, mesh=str(f / "nomesh.stl")), r"nomesh\.stl"),
    "plan: a mesh that is not a mesh": (lambda f: _plan_args(f, mesh=str(_file(f, "junk.stl", "solid x\nnot a facet\n"))),
                                        r"junk\.stl"),
    "plan: an unsafe YAML tag": (lambda f: ["plan", str(_file(f, "evil.yaml", "name: !!python/object/apply:os.system ['true']")),
                                            "--out", str(f / "out")], r"evil\.yaml"),
    "plan: negative max_layers": (lambda f: ["plan", str(_problem(f, problem_changes={"planning": {"max_layers": -1}})), "--out",
                                             str(f / "out"), "--quiet"], r"problem\.yaml: planning\.max_layers"),
    "cell: no such file": (lambda f: ["cell", str(f / "nope.yaml")], r"nope\.yaml"),
    "cell: YAML broken": (lambda f: ["cell", str(_file(f, "cell.yaml", "groups: [\n"))], r"cell\.yaml"),
    "cell: misspelt key": (lambda f: ["cell", str(_cell(f, lambda d: d.update(grups=[])))], r"cell\.yaml: grups"),
    "validate: no such job": (lambda f: ["validate", str(f / "NOPE.JBI")], r"NOPE\.JBI"),
    "validate: a job that is binary": (lambda f: ["validate", str(_file(f, "BIN.JBI", "\x00\x01\x02"))], r"BIN\.JBI:1: ", 1),
    "simulate: no such problem": (lambda f: ["simulate", str(f / "nope.yaml"), "--out", str(f / "sim"), "--quiet"], r"nope\.yaml"),
    "simulate: replay from a missing run": (lambda f: ["simulate", "wall_er4043", "--out", str(f / "sim"), "--strategy", "replay",
                                                       "--replay-from", str(f / "norun"), "--quiet"], r"norun"),
    "update: a scan that is not a scan": (lambda f: ["update", str(_file(f, "scan.npz", "not a zip")), "--plan",
                                                     str(_plan_folder(f, layers=True))],
                                          r"scan\.npz: not a readable scan file"),
    "update: a plan folder without layers.csv": (lambda f: ["update", str(_file(f, "scan.npz")), "--plan", str(_plan_folder(f))],
                                                 r"scan\.npz|layers\.csv"),
    "bench: no such problem": (lambda f: ["bench", str(f / "nope.yaml"), "--out", str(f / "bench"), "--quiet"], r"nope\.yaml"),
    "bench: zero workers": (lambda f: ["bench", "wall_er4043", "--out", str(f / "bench"), "--workers", "0", "--quiet"],
                            r"workers must be >= 1"),
})


CASES.update({  # issue 25
    # 1. bundled names wherever a file is taken; an unknown name lists the bundled ones
    "cell: unknown bundled name": (lambda f: ["cell", "rpi_tesbed"], r"rpi_tesbed: .*no bundled cell .*rpi_testbed, "),
    "plan: unknown bundled problem": (lambda f: ["plan", "nosuch", "--out", str(f / "out")],
                                      r"nosuch: .*no bundled problem .*wall_er4043"),
    "plan: problem names an unknown part": (lambda f: ["plan", str(_problem(f, problem_changes={"part": "wal"})), "--out",
                                                       str(f / "out"), "--quiet"],
                                            r"problem\.yaml: part: .*'wal'.*bundled parts: .*wall"),
    "validate: --cell an unknown name": (lambda f: ["validate", str(f), "--cell", "rpi"], r"rpi: .*bundled cells: rpi_testbed"),
    "replay: --cell an unknown name": (lambda f: ["replay", str(f), "--cell", "rpi"], r"rpi: .*bundled cells: rpi_testbed"),
    "replay: neither --cell nor --plan": (lambda f: ["replay", str(f)], r"--cell CELL.*--plan PLAN_DIR"),
    "validate: an empty folder": (lambda f: ["validate", str(f)], r"no job files \(\*\.JBI\)"),
    # 2. a misspelt key names itself and the closest known one, in every kind of file
    "part: misspelt required key": (lambda f: _plan_args(f, bead_widht_mm=4.0),
                                    r"part\.yaml: bead_widht_mm: unknown key 'bead_widht_mm' \(did you mean 'bead_width_mm'\?\)$"),
    "problem: misspelt key": (lambda f: ["plan", str(_problem(f, problem_changes={"planning": {"max_layer": 2}})), "--out",
                                         str(f / "out"), "--quiet"],
                              r"problem\.yaml: planning\.max_layer: unknown key 'max_layer' \(did you mean 'max_layers'\?\)"),
    "scenario: misspelt key": (lambda f: ["simulate", str(_problem(f, problem_changes={"simulation": {
                                   "scenario": "aluminium", "plant": {"noise_mmm": 0.1}}})), "--out", str(f / "sim"), "--quiet"],
                               r"plant\.noise_mmm: unknown key 'noise_mmm' \(did you mean 'noise_mm'\?\)"),
    "cell: misspelt nested key": (lambda f: ["cell", str(_cell(f, lambda d: _joint(d, "R1", 0).update(max_vel_deg=1.0)))],
                                  r"groups\[0\]\.joints\[0\]\.max_vel_deg: unknown key 'max_vel_deg' \(did you mean 'max_vel_deg_s'\?\)"),
    "part: footprint just off the plate": (lambda f: _plan_args(f, placement={"yaw_deg": 0.0, "offset_mm": [117.5, 0.0]}),
                                           r"reaches 150\.01 mm from the plate centre, 0\.01 mm beyond"),
    # 3. no traceback from any input
    "update: a scan that starts as a zip": (lambda f: ["update", str(_file(f, "scan.npz", "PK\x03\x04 and then not a zip")),
                                                      "--plan", str(_plan_folder(f, layers=True))],
                                            r"scan\.npz: not a readable scan file"),
    "update: a plan summary without speed caps": (lambda f: ["update", str(_file(f, "scan.npz")), "--plan",
                                                             str(_plan_folder(f, layers=True, drop="speed_caps_mm_s"))],
                                                  r"summary\.json: no 'speed_caps_mm_s'"),
    "replay: --view a folder": (lambda f: ["replay", str(_jobs(f)), "--cell", "rpi_testbed", "--view", str(f)],
                                r"is a folder, not a file"),
    "replay: a million samples a line": (lambda f: ["replay", str(_jobs(f)), "--cell", "rpi_testbed", "--samples", "1000000"],
                                         r"samples_per_line must be an integer from 1 to 100"),
    # 4. the cell file's export block: what a DX200 takes
    "cell: export TIMER true": (lambda f: ["cell", str(_export_cell(f, {"interpass": {"timer_s": True}}))],
                                r"export\.interpass\.timer_s: Input should be a valid number"),
    "cell: export output 100000000": (lambda f: ["cell", str(_export_cell(f, {"scanner_output": 100000000}))],
                                      r"export\.scanner_output: Input should be less than or equal to 4096"),
    "cell: export input 5000": (lambda f: ["cell", str(_export_cell(f, {"interpass": {"wait_input": 5000}}))],
                                r"export\.interpass\.wait_input: Input should be less than or equal to 4096"),
})


CASES.update({  # issue 25, item 3: checks before work (a plan refuses what a simulation would, before planning)
    "plan: an unknown simulation.scenario": (lambda f: ["plan", str(_problem(f, problem_changes={"simulation": {
                                                 "scenario": "aluminum"}})), "--out", str(f / "out"), "--quiet"],
                                             r"problem\.yaml: simulation: scenario: .*'aluminum'.*bundled scenarios: aluminium"),
    "plan: a misspelt scenario key": (lambda f: ["plan", str(_problem(f, problem_changes={"simulation": {
                                          "scenario": "aluminium", "scanner": {"rate_hzz": 50}}})), "--out", str(f / "out"),
                                          "--quiet"],
                                      r"scanner\.rate_hzz: unknown key 'rate_hzz' \(did you mean 'rate_hz'\?\)"),
    "check: neither a problem nor a part": (lambda f: ["check", "wal"],
                                            r"wal: <file>: .*no bundled problem or part .*problems: .*wall_er4043.*parts: .*wall"),
    "check: a part with a misspelt key": (lambda f: ["check", str(_problem(f, {"stop_trun_deg": 100}).parent / "part.yaml")],
                                          r"part\.yaml: stop_trun_deg: unknown key 'stop_trun_deg' \(did you mean 'stop_turn_deg'\?\)"),
    "check: a problem naming a missing cell": (lambda f: ["check", str(_problem(f, problem_changes={"cell": "rpi"}))],
                                               r"problem\.yaml: cell: .*'rpi'.*bundled cells: rpi_testbed"),
    "plan: a scenario value out of range": (lambda f: ["plan", str(_problem(f, problem_changes={"simulation": {
                                                "scenario": "aluminium", "plant": {"levelling": 2}}})), "--out",
                                                str(f / "out"), "--quiet"], r"plant\.levelling"),
})


def _plan_folder(folder: Path, layers: bool = False, drop: str = "") -> Path:
    """A plan folder cut short: its summary.json without key `drop` (and, with `layers`, a layers.csv of two
    straight layers)."""
    import json

    import numpy as np

    from waamopt.plan.folder import write_layers_csv
    from waamopt.slicing.layer import Layer

    plan = folder / "plan"
    plan.mkdir()
    summary = {"problem": "wall_er4043", "mode": "stepwise", "scanning": True, "steps": [], "material": "ER4043",
               "feed_ipm": 160, "nominal_speed_mm_s": 6.0, "speed_caps_mm_s": [4.0, 12.0]}
    summary.pop(drop, None)
    (plan / "summary.json").write_text(json.dumps(summary))
    if layers:
        x = np.linspace(-0.03, 0.03, 31)
        write_layers_csv(plan / "layers.csv", [Layer(k, np.c_[x, 0 * x, 0 * x + 0.002 * (k + 1)], np.tile([0.0, 0.0, 1.0], (31, 1)),
                                                     np.full(31, 0.002)) for k in range(2)])
    return plan


def _jobs(folder: Path) -> Path:
    """A folder of one job file."""
    jobs = folder / "jobs"
    jobs.mkdir()
    _file(jobs, "A.JBI", "/JOB\r\n")
    return jobs


def _export_cell(folder: Path, export: dict) -> Path:
    return _cell(folder, lambda d: d.update(export=export))


def _file(folder: Path, name: str = "a_file", text: str = "not what was asked for") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def _half_plan(folder: Path) -> Path:
    plan = folder / "plan"
    plan.mkdir()
    (plan / "summary.json").write_text('{"problem": "wall_er4043", "steps": [')  # cut while being written
    return plan


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_refused_naming_what_and_where(name, tmp_path, capsys):
    build, message, *code = CASES[name]
    code = code[0] if code else 2  # 2: bad input; 1: a file read whole, with problems (FILE:LINE on stdout)
    args = build(tmp_path)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")}
    assert main(args) == code, name
    captured = capsys.readouterr()
    err = captured.err if code == 2 else captured.out
    assert "Traceback" not in err and (code != 2 or err.startswith("waamopt: ")), err
    assert len(err.strip().splitlines()) <= 3, err  # a message, not a dump
    assert re.search(message, err), err
    after = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")}
    assert after == before, f"{name}: left {sorted(set(after) - set(before))}"  # nothing written or changed
