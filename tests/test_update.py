"""`waamopt update` on a real cell, as an operator drives it (issue 23): each update writes the next layer's
INFORM jobs (replayed clean, or exit 1 and nothing written); the update's state is a journal (another plan's
state, a layer updated twice, an older layer, two updates at once, a damaged state: refused with a message,
the folder as it was); a kill -9 or a SIGTERM in the middle of an update leaves nothing half-written.

The cell is simulated: the plant welds the weld the controller would interpolate from the jobs loaded for
the layer (their replay), the scanner scans along the plan's scan motion, `scanning.write_scan` writes the
scan an operator would feed the update."""

import dataclasses
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from planning import fast_problem

from waamopt.cli import main
from waamopt.errors import JobsNotClean
from waamopt.export import FollowTolerance, ReplaySettings, read_job, replay_jobs
from waamopt.export.replay import replayed_scene
from waamopt.loop import next_layer, runtime
from waamopt.loop.runtime import update_from_scan
from waamopt.output import write_plan
from waamopt.paths import MotionKind
from waamopt.plan import plan_part
from waamopt.plan.folder import PlanFolder
from waamopt.problem import load_problem
from waamopt.process import deposition_model
from waamopt.resources import data_path
from waamopt.scanning import write_scan
from waamopt.sim import SimulatedPlant, SimulatedScanner, problem_scenario
from waamopt.units import MM

ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
FAST_SCANNER = {"points_per_profile": 150}


class SimulatedCell:
    """The cell of a plan folder, simulated: `weld(layer, jobs_dir)` deposits along the weld of the layer's
    WELD job as the controller interpolates it (the jobs' replay), `scan(layer, path)` scans the part along
    the plan's scan of the layer and writes the scan file."""

    def __init__(self, folder: PlanFolder, problem):
        self.folder, self.cell, self.layers = folder, folder.cell(), folder.layers()
        s = folder.summary
        self.scenario = problem_scenario(problem)
        model = deposition_model(s["material"], s["feed_ipm"])
        self.plant = SimulatedPlant.from_scenario(self.scenario, model, s["bead_width_mm"] * MM)
        self.steps = {(row["layer"], row["kind"]): i for i, row in enumerate(s["steps"])}

    def weld(self, layer: int, jobs_dir: Path) -> None:
        report = replay_jobs(jobs_dir, self.cell, None, ReplaySettings(collisions=False))
        name = next(j.name for j in report.jobs if j.name.endswith(f"L{layer:03d}_WELD"))
        scene = replayed_scene(report, self.cell)
        welds = [step for step, job in zip(scene.steps, _scene_jobs(report)) if step.kind is MotionKind.WELD and job == name]
        assert len(welds) == 1, f"layer {layer}: {len(welds)} welds in {name}"
        self.plant.deposit(self.layers[layer], welds[0].trajectory)

    def scan(self, layer: int, path: Path) -> Path:
        trajectory = self.folder.motion(self.steps[(layer, "scan")], self.cell)
        scanner = SimulatedScanner(self.cell, self.scenario.scanner, self.scenario.seed)
        write_scan(scanner.scan(trajectory, self.plant.surface, layer), path)
        return path


def _scene_jobs(report) -> list[str]:
    """The job of each step of `replayed_scene(report)` (steps follow the lines, one per job and arc state)."""
    names, last = [], None
    for line in report.lines:
        key = (line.arc, line.job.name)
        if key != last:
            names.append(line.job.name)
            last = key
    return names


def snapshot(folder: Path) -> dict:
    """Every entry under `folder`: its kind and, for a file, its content's hash."""
    return {str(p.relative_to(folder)): "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*"))}


def plan_through_the_cli(tmp_path: Path, layers: int) -> tuple[Path, object]:
    problem = fast_problem(tmp_path, max_layers=layers, simulation__scanner=FAST_SCANNER)
    out = tmp_path / "plan"
    assert main(["plan", str(problem), "--out", str(out), "--no-plots", "--no-view", "--quiet"]) == 0
    return out, load_problem(problem)


def weld_jobs(jobs_dir: Path) -> list:
    """The weld lines' V (mm/s) of the layer's WELD job, in order."""
    job = read_job(next(jobs_dir.glob("*_WELD.JBI")))
    lines, on = [], False
    for instruction in job.instructions:
        if isinstance(instruction, str):
            on = {"ARCON": True, "ARCOF": False}.get(instruction.split(" ")[0], on)
        elif on:
            lines.append(instruction.moves[0].v)
    return lines


def wait_for(predicate, process, timeout: float = 120.0) -> bool:
    """Poll every millisecond until predicate() or the process ends; True if predicate() held."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        if process.poll() is not None:
            return predicate()
        time.sleep(0.001)
    return False


def update_process(scan: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "waamopt.cli", "update", str(scan), "--plan", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in [*out.iterdir(), *(out / "updates").iterdir()] if p.name.startswith("."))


@pytest.mark.slow
def test_a_five_layer_print_through_the_cli_with_a_kill_in_the_middle(tmp_path, capsys):
    """plan; per layer: weld what the loaded jobs do, scan, `waamopt update`, `validate` and `replay` the new
    jobs; the update of layer 3 killed (SIGKILL) while it writes, then the same command again."""
    out, problem = plan_through_the_cli(tmp_path, 5)
    cell = SimulatedCell(PlanFolder.open(out), problem)
    cell_file = cell.folder.summary["cell_file"]
    for k in range(5):
        cell.weld(k, out / "jobs" if k == 0 else out / "updates" / f"L{k:03d}" / "jobs")
        scan = cell.scan(k, tmp_path / f"scan_L{k:03d}.npz")
        if k == 4:
            break
        command = ["update", str(scan), "--plan", str(out)]
        if k == 2:
            killed = update_process(scan, out)
            caught = wait_for(lambda: any((out / "updates").glob(".L003.partial-*")), killed)
            killed.kill()
            killed.wait(timeout=60)
            assert caught, killed.stderr.read()  # killed while it wrote layer 3
            assert not (out / "updates" / "L003").exists() and any((out / "updates").glob(".L003.partial-*"))
        capsys.readouterr()
        assert main(command) == 0
        printed = capsys.readouterr().out
        new = out / "updates" / f"L{k + 1:03d}"
        files = sorted((new / "jobs").glob("*.JBI"))
        assert [str(f) for f in files if str(f) in printed] == [str(f) for f in files]  # what to load
        assert f"start {cell.folder.summary['problem'].upper()}_L{k + 1:03d}_MAIN" in printed
        assert main(["validate", "--cell", cell_file, *map(str, files)]) == 0
        assert main(["replay", str(new / "jobs"), "--cell", cell_file]) == 0
        assert leftovers(out) == []  # the killed update's temporary folder is gone, no lock left
        record = json.loads((new / "update.json").read_text())
        speeds = np.array(record["speeds_mm_s"])
        if k == 0:  # layer 1 is a base layer: the nominal speed, the plan's weld
            assert record["kind"] == "nominal" and np.allclose(speeds, cell.folder.summary["nominal_speed_mm_s"], atol=1e-3)
        else:  # closed loop: per-segment speeds on the controller's 0.1 mm/s steps, one weld line per speed
            assert record["kind"] == "closed_loop" and np.ptp(speeds) >= 0.2
            np.testing.assert_allclose(speeds * 10, np.round(speeds * 10), atol=1e-6)
            written = weld_jobs(new / "jobs")
            changes = int(np.count_nonzero(np.diff(speeds)))
            assert len(written) >= changes + 1
            assert set(np.round(written[1:-1], 1)) <= set(np.round(speeds, 1))  # (the end lines hold the ramps)
    entries = [json.loads((out / "updates" / f"L{k:03d}" / "state.json").read_text()) for k in range(1, 5)]
    assert [e["scanned_layer"] for e in entries] == [0, 1, 2, 3]
    assert len({e["plan"] for e in entries}) == 1


@pytest.fixture(scope="module")
def journal(tmp_path_factory):
    """A 6-layer wall planned through the CLI, layers 0-2 welded (with the jobs of their updates) and scanned
    by the simulated cell, the updates of layers 1 and 2 done: (plan folder, scans by layer, problem)."""
    tmp = tmp_path_factory.mktemp("journal")
    out, problem = plan_through_the_cli(tmp, 6)
    cell = SimulatedCell(PlanFolder.open(out), problem)
    scans = {}
    for k in range(3):
        cell.weld(k, out / "jobs" if k == 0 else out / "updates" / f"L{k:03d}" / "jobs")
        scans[k] = cell.scan(k, tmp / f"scan_L{k:03d}.npz")
        if k < 2:
            assert main(["update", str(scans[k]), "--plan", str(out)]) == 0
    return out, scans, problem


@pytest.fixture()
def updated(journal, tmp_path):
    """A copy of the journal's plan folder (updates of layers 1 and 2 done) and its scans."""
    out, scans, _ = journal
    copy = tmp_path / "plan"
    shutil.copytree(out, copy)
    return copy, scans


def refused(command: list, folder: Path, capsys, *expected: str) -> str:
    """Run the command: exit 2, stderr naming every `expected`, the folder as it was."""
    before = snapshot(folder)
    capsys.readouterr()
    assert main(command) == 2
    err = capsys.readouterr().err
    for text in expected:
        assert text in err, err
    assert "Traceback" not in err
    assert snapshot(folder) == before
    return err


def test_a_layer_updated_already_is_refused_and_redone_from_the_state_before_it(updated, capsys):
    out, scans = updated
    first = json.loads((out / "updates" / "L002" / "update.json").read_text())
    refused(["update", str(scans[1]), "--plan", str(out)], out, capsys, "layer 2 was updated already",
            str(scans[1].resolve()), "(this scan)", "--redo")
    assert main(["update", str(scans[1]), "--plan", str(out), "--redo"]) == 0
    again = json.loads((out / "updates" / "L002" / "update.json").read_text())
    assert again["speeds_mm_s"] == first["speeds_mm_s"] and again["carry_mm"] == first["carry_mm"]  # from L001's state
    assert main(["update", str(scans[2]), "--plan", str(out)]) == 0  # and the next layer goes on from the redone one
    entry = json.loads((out / "updates" / "L003" / "state.json").read_text())
    assert entry["state"]["layer"] == 2 and entry["scanned_layer"] == 2


def test_an_older_layer_is_refused(updated, capsys):
    out, scans = updated
    for redo in ([], ["--redo"]):
        refused(["update", str(scans[0]), "--plan", str(out), *redo], out, capsys, "layer 1 is older than the last "
                f"update of its region ({out / 'updates' / 'L002'}", "from the scan of layer 2")


def test_another_plans_state_is_refused(updated, capsys):
    out, scans = updated
    path = out / "updates" / "L002" / "state.json"
    entry = json.loads(path.read_text())
    path.write_text(json.dumps(dict(entry, plan="0123456789abcdef")))
    refused(["update", str(scans[2]), "--plan", str(out)], out, capsys, str(path), "another plan",
            "plan 0123456789abcdef", f"move {out / 'updates'} away")


@pytest.mark.parametrize("damage, says", [
    ("junk", "not a readable update state"),
    ("truncated", "not a readable update state"),
    ("list", "a JSON list, not an object"),
    ("nan", "NaN is not a number"),
    ("folder", "a folder, not the update's state file"),
    ("missing key", "key 'state.law'"),
    ("missing", "missing"),
])
def test_a_damaged_state_is_a_clear_error(updated, capsys, damage, says):
    out, scans = updated
    path = out / "updates" / "L002" / "state.json"
    text = path.read_text()
    if damage == "junk":
        path.write_bytes(b"\x00\xff garbage")
    elif damage == "truncated":
        path.write_text(text[: len(text) // 2])
    elif damage == "list":
        path.write_text("[1, 2, 3]\n")
    elif damage == "nan":
        entry = json.loads(text)
        entry["state"]["top_offset_m"] = float("nan")
        path.write_text(json.dumps(entry))
    elif damage == "folder":
        path.unlink()
        path.mkdir()
    elif damage == "missing key":
        entry = json.loads(text)
        del entry["state"]["law"]
        path.write_text(json.dumps(entry))
    else:
        path.unlink()
    refused(["update", str(scans[2]), "--plan", str(out)], out, capsys, str(path), says, "nothing was written",
            f"To go on: move {path.parent} away")


def test_the_state_of_an_older_waamopt_is_refused(updated, capsys):
    out, scans = updated
    (out / "updates" / "state.json").write_text(json.dumps({"regions": {"0": {"layer": 1}}}))
    refused(["update", str(scans[2]), "--plan", str(out)], out, capsys, "the update state of an older waamopt",
            f"move {out / 'updates'} away")


def test_what_a_killed_update_left_is_removed_by_the_next(updated):
    out, scans = updated
    (out / "updates" / ".L003.partial-x1").mkdir()
    (out / "updates" / ".L003.partial-x1" / "speeds.csv").write_text("half")
    (out / "updates" / ".L003.lock").write_text("")
    (out / ".updates.lock").write_text("")  # a killed update's lock file: free, taken over
    assert main(["update", str(scans[2]), "--plan", str(out)]) == 0
    assert leftovers(out) == [] and (out / "updates" / "L003" / "jobs").is_dir()


def test_replayed_jobs_that_are_not_clean_exit_1_and_write_nothing(updated, monkeypatch, capsys):
    out, scans = updated
    before = snapshot(out)
    strict = ReplaySettings(tolerance=FollowTolerance(path_mm=1e-6))  # no job follows the plan that closely

    def replayed_strictly(step, folder, cell):
        return next_layer.write_layer_jobs(step, folder, cell, replay=strict)

    monkeypatch.setattr(runtime, "write_layer_jobs", replayed_strictly)
    assert main(["update", str(scans[2]), "--plan", str(out)]) == 1
    err = capsys.readouterr().err
    assert "layer 3: the replay of its jobs is not clean" in err and "mm from the planned path" in err
    assert snapshot(out) == before


def test_two_updates_at_once_one_wins(updated):
    out, scans = updated
    processes = [update_process(scans[2], out) for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in processes]
    assert sorted(code for code, _ in results) == [0, 2], results
    loser = next(err for code, err in results if code == 2)
    assert "layer 3 was updated already" in loser or "another `waamopt update` is running" in loser
    assert (out / "updates" / "L003" / "state.json").is_file() and leftovers(out) == []


def test_a_second_update_waits_briefly_then_is_refused(updated, monkeypatch):
    from waamopt.files import exclusive

    out, scans = updated
    with exclusive(out / ".updates.lock", "held by the test"):
        start = time.monotonic()
        with pytest.raises(Exception, match="another `waamopt update` is running on this plan folder"):
            update_from_scan(scans[2], out, wait=0.5)
        assert time.monotonic() - start >= 0.5
    assert not (out / "updates" / "L003").exists()


def test_sigterm_during_an_update_exits_143_and_leaves_nothing(updated):
    out, scans = updated
    before = snapshot(out)
    process = update_process(scans[2], out)
    caught = wait_for(lambda: any((out / "updates").glob(".L003.partial-*")), process)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 143 and caught
    assert "interrupted by SIGTERM" in process.stderr.read()
    assert snapshot(out) == before  # no L003, no temporary folder, no lock


@pytest.mark.slow
def test_sigterm_during_plan_exits_143_and_leaves_nothing(tmp_path):
    problem = fast_problem(tmp_path, max_layers=3)
    out = tmp_path / "out" / "plan"
    out.parent.mkdir()
    process = subprocess.Popen([sys.executable, "-m", "waamopt.cli", "plan", str(problem), "--out", str(out), "--quiet"],
                               stderr=subprocess.PIPE, text=True, env=ENV)
    caught = wait_for(lambda: any(out.parent.glob(".plan.partial-*")), process)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=120) == 143 and caught
    assert list(out.parent.iterdir()) == []  # no folder, no half-written one, no lock


STEPWISE_SCANNING = sorted(p.stem for p in data_path("problems").glob("*.yaml")
                           if p.stem not in ("cylinder_er4043", "wall_er4043_weld_only"))


def first_two_levels(tmp_path: Path, name: str):
    """The problem planned far enough for its first pass's region to have a pass one level up."""
    for passes in (2, 4, 6):
        problem = load_problem(fast_problem(tmp_path, name, max_layers=passes, simulation__scanner=FAST_SCANNER))
        plan = plan_part(problem)
        first = plan.layers[plan.welds()[0].layer]
        if any(plan.layers[s.layer].region == first.region and plan.layers[s.layer].level == first.level + 1
               for s in plan.welds()):
            return problem, plan
    raise AssertionError(f"{name}: no second level of its first region in {passes} passes")


@pytest.mark.slow
@pytest.mark.parametrize("name", STEPWISE_SCANNING)
def test_the_first_update_of_every_bundled_stepwise_problem_works(name, tmp_path):
    """The first pass welded as planned and scanned; its update writes the next pass of its region (a base
    layer on most parts) with jobs that replay clean - or, where the plan's own jobs of that layer do not
    replay clean either (corners and scans the controller cannot follow within the replay's tolerances yet:
    issue 24), refuses its jobs (JobsNotClean: exit 1) and writes nothing."""
    problem, plan = first_two_levels(tmp_path, name)
    out = write_plan(plan, tmp_path / "plan", plots=False, view=False)
    cell = SimulatedCell(PlanFolder.open(out), problem)
    first = plan.welds()[0].layer
    cell.weld(first, out / "jobs")
    scan = cell.scan(first, tmp_path / "scan.npz")
    above = next(l.index for l in plan.layers if l.region == plan.layers[first].region
                 and l.level == plan.layers[first].level + 1)
    planned = json.loads((out / "summary.json").read_text())["replay"]["problems"]
    own = {p.split(": ")[0] for p in planned if f"_L{above:03d}_" in p.split(": ")[0]}
    try:
        done = update_from_scan(scan, out)
    except JobsNotClean as exc:
        assert own, f"{name}: the update's jobs of layer {above} are refused, the plan's replay clean: {exc}"
        assert not (out / "updates").exists() or not any((out / "updates").iterdir())
        return
    assert done.layer == above and done.replay["ok"]  # (the layer's jobs on their own; the plan's replay of the
    # whole part may still find a line of that layer's scan off, e.g. the triangle tube's L004 scan: a known gap)
    assert done.jobs[0].name.endswith(f"L{above:03d}_MAIN.JBI")
    assert main(["validate", "--cell", str(plan.cell.source), *map(str, done.jobs)]) == 0


def test_a_plan_folder_without_its_exact_motions_is_refused(updated, capsys):
    """A plan folder written before motions.npz (only the sampled trajectory CSVs) cannot be updated: the
    next layer's jobs need the motions as planned."""
    out, scans = updated
    (out / "motions.npz").unlink()
    refused(["update", str(scans[2]), "--plan", str(out)], out, capsys, str(out), "no motions.npz", "plan it again")
