"""The reach pre-check (issue 15, item 6): a part the cell cannot reach fails on its top layer before the
layers below it are planned; a part that plans is planned exactly as without the check."""

import numpy as np
import pytest
import yaml
from planning import fast_problem, short_tube_problem, tall_wall_problem

from waamopt.plan.continuous import ContinuousPlanner
from waamopt.plan.stepwise import StepwisePlanner
from waamopt.errors import CollisionFound, Unreachable
from waamopt.plan import plan_part
from waamopt.problem import load_problem


def welded_layers(monkeypatch, problem) -> tuple[list[int], Exception]:
    """The layers weld_layer was asked for, in order, and the error plan_part raised with the wall's top
    layer made unreachable."""
    real, asked = StepwisePlanner.weld_layer, []

    def weld_layer(self, k, layer, *args):
        asked.append(k)
        if layer.index == len(self.layers) - 1:
            raise Unreachable(f"layer {k}: weld point 3 of 9: constraint 'x' violated")
        return real(self, k, layer, *args)

    monkeypatch.setattr(StepwisePlanner, "weld_layer", weld_layer)
    with pytest.raises(Unreachable) as failure:
        plan_part(problem)
    return asked, failure.value


def test_the_top_layer_is_tried_first(tmp_path, monkeypatch):
    asked, error = welded_layers(monkeypatch, load_problem(fast_problem(tmp_path, max_layers=4, placement__yaw_deg=0)))
    assert asked == [3]  # nothing below it was planned
    assert str(error).startswith("pre-check (the top layer planned first, alone): layer 3: weld point 3 of 9")


def test_without_the_check_the_layers_are_planned_in_order(tmp_path, monkeypatch):
    problem = load_problem(fast_problem(tmp_path, max_layers=4, placement__yaw_deg=0, planning__reach_check=False))
    asked, error = welded_layers(monkeypatch, problem)
    assert asked == [0, 1, 2, 3] and str(error).startswith("layer 3:")


@pytest.mark.slow
def test_the_check_changes_nothing_in_a_plan_that_works(tmp_path):
    plans = [plan_part(load_problem(fast_problem(tmp_path, max_layers=3, planning__reach_check=check)))
             for check in (True, False)]
    assert plans[0].solver_stats["reach_check_s"] > 0 and plans[1].solver_stats["reach_check_s"] < 0.01
    assert [s.kind for s in plans[0].steps] == [s.kind for s in plans[1].steps]
    for with_check, without in zip(plans[0].steps, plans[1].steps):
        np.testing.assert_array_equal(with_check.trajectory.q, without.trajectory.q)


@pytest.mark.slow
def test_a_wall_too_tall_for_the_cell_fails_before_its_layers_are_planned(tmp_path):
    """800 mm, 342 layers: planned in order, it fails at layer 282 after ~70 s (bench_reach_check.py)."""
    problem = tall_wall_problem(tmp_path, 800.0, placement__yaw_deg=0.0)
    done = []
    with pytest.raises((Unreachable, CollisionFound)) as failure:
        plan_part(load_problem(problem), progress=lambda layers, _total: done.append(layers))
    assert str(failure.value).startswith("pre-check (the top layer planned first, alone): layer 341")
    assert max(done, default=0) == 0  # no layer was planned before it failed


def test_the_helix_is_tried_on_its_last_turn_first(tmp_path, monkeypatch):
    real, asked = ContinuousPlanner.helix_window, []

    def helix_window(self, windows, w, *args):
        asked.append((w, len(windows.s)))
        if w == len(windows.s) - 1:
            raise Unreachable(f"layer {windows.helix.index}: weld point 5 of 20: constraint 'x' violated")
        return real(self, windows, w, *args)

    monkeypatch.setattr(ContinuousPlanner, "helix_window", helix_window)
    problem = short_tube_problem(tmp_path, 5)
    problem.write_text(yaml.safe_dump({**yaml.safe_load(problem.read_text()), "placement": {"yaw_deg": 0.0}}))
    with pytest.raises(Unreachable, match=r"^pre-check \(the helix's last turn planned first, alone\): layer 2: "):
        plan_part(load_problem(problem))
    (last, windows), = asked  # the only window solved: the last
    assert windows > 1 and last == windows - 1
