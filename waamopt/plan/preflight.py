"""The checks before work (`waamopt check`): what planning a problem, or a part on its own, will meet, in
seconds and without planning it. The deposition model of the part's material and wire feed; the nominal torch
speed, the speed caps and the layer thickness they allow (`speed_settings`); the placement on the plate and
the slicing (`placed_layers`: layers, their thickness, the corners of the section with their turn and how each
is welded); the reach pre-check (`reach_check`: the top layer of each region planned alone, as `plan_part`
does first), at each placement `plan_part` would try until one passes."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..cell import Cell
from ..errors import CollisionFound, InvalidInput, Unreachable
from ..part import Part
from ..problem import Problem
from ..process import DepositionModel, deposition_model
from ..scenario import problem_scenario
from ..slicing.layer import Layer
from ..units import MM
from .planner import load_inputs, no_placement, placed_layers, planned, plate_radius, reach_check, speed_settings
from .sequencing import Sequencer
from .solvers import Clock, Solvers

CHECKS = ("deposition model", "speeds", "placement", "slicing", "reach")
TURN_GROUP_DEG = 5.0  # corners whose turns round to the same multiple of this are reported together


@dataclass(frozen=True)
class Finding:
    """One check: its name (CHECKS), whether it held (None: not run, a check before it failed) and what it found."""

    name: str
    held: Optional[bool]
    found: str


@dataclass(frozen=True, eq=False)
class Preflight:
    """What the checks found: each check (`findings`, in CHECKS order) and the values behind them (None where
    the check that makes them failed): the model, the nominal speed, the caps and the thickness they allow
    (m/s, m), the yaw (deg) at which the part passed, the placed part and its layers."""

    problem: Problem
    cell: Cell
    part: Part
    findings: tuple[Finding, ...]
    model: Optional[DepositionModel] = None
    nominal: Optional[float] = None
    caps: Optional[tuple[float, float]] = None
    thickness: Optional[tuple[float, float]] = None
    yaw: Optional[float] = None
    placed: Optional[Part] = None
    layers: tuple[Layer, ...] = ()
    time_s: float = 0.0

    @property
    def holds(self) -> bool:
        return all(f.held is not False for f in self.findings)

    def corners(self) -> list[dict]:
        """The corners of the section over every layer, grouped by how they are welded and their turn (to
        TURN_GROUP_DEG): the turn (deg, the group's median), how (blended, stop-turn-go, sharp), the arc's radius
        (mm, median; 0 unless blended), how many a layer has (the most) and the levels they are on."""
        seen, groups = set(), {}
        for layer in self.layers:
            for corner in layer.corners:
                key = (layer.level, tuple(np.round(np.asarray(corner.point) / MM, 1)))  # (a stop at two passes' ends)
                if key in seen:
                    continue
                seen.add(key)
                group = groups.setdefault((corner.how, round(corner.turn_deg / TURN_GROUP_DEG)), {})
                group.setdefault(layer.level, []).append(corner)
        out = []
        for (how, _), levels in sorted(groups.items(), key=lambda item: (item[0][1], item[0][0])):
            every = [c for corners in levels.values() for c in corners]
            out.append({"turn_deg": round(float(np.median([c.turn_deg for c in every])), 1), "how": how,
                        "radius_mm": round(float(np.median([c.radius for c in every])) / MM, 2),
                        "per_layer": max(len(c) for c in levels.values()), "levels": [min(levels), max(levels)]})
        return out

    def summary(self) -> dict:
        """Plain data: what was checked and what each check found (`checks`, `holds`), and the figures."""
        part, spec = self.part, self.problem.spec
        mm = lambda pair: None if pair is None else [round(v / MM, 4) for v in pair]  # noqa: E731
        planned_layers = planned(self.problem, self.layers)
        return {
            "problem": self.problem.name, "source": str(self.problem.source), "part": part.name, "cell": self.cell.name,
            "material": part.material, "feed_ipm": part.feed_ipm, "mode": part.mode,
            "deposition_model": None if self.model is None else {
                "a": self.model.a, "b": self.model.b, "speed_range_mm_s": list(self.model.speed_range_mm_s),
                "height_range_mm": [round(v, 4) for v in self.model.height_range_mm()], "source": self.model.source},
            "nominal_speed_mm_s": None if self.nominal is None else round(self.nominal / MM, 4),
            "nominal_from": "process.torch_speed_mm_s" if spec.process.torch_speed_mm_s else "the deposition model at layer_height_mm",
            "speed_caps_mm_s": mm(self.caps), "thickness_range_mm": mm(self.thickness),
            "layer_height_mm": round(part.layer_height / MM, 4), "base_layers": part.base_layers,
            "base_layer_height_mm": round(part.base_layer_height / MM, 4), "bead_width_mm": round(part.bead_width / MM, 4),
            "placement_yaw_deg": None if self.yaw is None else round(self.yaw, 3),
            "footprint_reach_mm": None if self.placed is None else round(float(np.max(np.linalg.norm(
                self.placed.mesh.vertices[:, :2], axis=1))) / MM, 2),
            "plate_radius_mm": round(plate_radius(self.cell) / MM, 2),
            "layers": len({layer.level for layer in self.layers}), "passes": len(self.layers),
            "planned_passes": len(planned_layers),
            "layer_thickness_mm": None if not self.layers else [
                round(float(min(np.min(layer.thickness) for layer in self.layers)) / MM, 4),
                round(float(max(np.max(layer.thickness) for layer in self.layers)) / MM, 4)],
            "corners": self.corners(), "stop_turn_deg": part.stop_turn_deg,
            "corner_deviation_mm": round(part.corner_deviation_ratio * part.bead_width / MM, 4),
            "simulation": simulation_note(self.problem),
            "checks": {f.name: {"held": f.held, "found": f.found} for f in self.findings},
            "holds": self.holds, "time_s": round(self.time_s, 3),
        }


def simulation_note(problem: Problem) -> str:
    """Which scenario `waamopt simulate` runs the problem on (its block is checked when the problem is loaded;
    an empty block takes the bundled scenario of the part's material, if there is one)."""
    try:
        scenario = problem_scenario(problem)
    except InvalidInput as exc:
        return f"none: {exc} (`simulate` needs a simulation: block; `plan` does not)"
    given = "the problem's simulation: block" if problem.spec.simulation else "the bundled scenario of the part's material"
    return f"scenario {scenario.name} ({given})"


def preflight(problem: Problem) -> Preflight:
    """Run the checks before work on a loaded problem (`load_problem`, or `part_problem` for a part alone).
    A file that cannot be read or a key out of range raises InvalidInput (as `plan` would); what the checks
    find is in the Preflight, every check after a failed one not run."""
    t0 = time.perf_counter()
    clock = Clock()
    cell, part = load_inputs(problem)
    findings: list[Finding] = []
    values: dict = {}

    def done() -> Preflight:
        findings.extend(Finding(name, None, "not checked: a check before it failed")
                        for name in CHECKS[len(findings):])
        return Preflight(problem, cell, part, tuple(findings), time_s=time.perf_counter() - t0, **values)

    try:
        values["model"] = model = deposition_model(part.material, part.feed_ipm)
    except InvalidInput as exc:
        findings.append(Finding("deposition model", False, f"{problem.part_path}: material / feed_ipm: {exc}"))
        return done()
    lo, hi = model.height_range_mm()
    findings.append(Finding("deposition model", True, f"{model.material} at {model.feed_ipm:g} ipm: ln dh = {model.a:.4g} ln v "
                            f"+ {model.b:.4g} (dh mm, v mm/s), identified at {model.v_min_mm_s:g}-{model.v_max_mm_s:g} "
                            f"mm/s: dh {lo:.2f}-{hi:.2f} mm"))
    try:
        nominal, caps, thickness = speed_settings(problem, part)
    except InvalidInput as exc:
        findings.append(Finding("speeds", False, str(exc)))
        return done()
    values.update(nominal=nominal, caps=caps, thickness=thickness)
    findings.append(Finding("speeds", True, f"nominal {nominal / MM:.2f} mm/s for layer_height_mm {part.layer_height / MM:g}; "
                            f"caps {caps[0] / MM:.2f}-{caps[1] / MM:.2f} mm/s, which lay {thickness[0] / MM:.2f}-"
                            f"{thickness[1] / MM:.2f} mm a layer"))
    solvers = Solvers(problem, cell, clock)
    failures, passed = [], False
    try:
        for yaw, placed, layers, misfit in placed_layers(problem, cell, part, thickness, clock):
            if misfit is not None:
                failures.append((yaw, misfit))
                continue
            values.update(yaw=yaw, placed=placed, layers=tuple(layers))
            try:
                reach_check(Sequencer(problem, cell, planned(problem, layers), part.bead_width, nominal, clock, solvers),
                            placed, caps)
            except (Unreachable, CollisionFound) as exc:
                failures.append((yaw, exc))
                continue
            passed = True
            break
    except InvalidInput as exc:  # the slicer refuses the part (at any yaw: it is sliced once placed)
        findings.append(Finding("placement", True, "on the plate"))
        findings.append(Finding("slicing", False, str(exc)))
        return done()
    if "placed" not in values:  # at no yaw on the plate
        findings.append(Finding("placement", False, str(no_placement(problem, part, failures))))
        return done()
    findings.append(Finding("placement", True, placement_text(values["yaw"], values["placed"], plate_radius(cell), failures)))
    layers = values["layers"]
    findings.append(Finding("slicing", True, f"{len({layer.level for layer in layers})} layers ({len(layers)} passes; the "
                            f"first {part.base_layers} base layers), {min(float(np.min(layer.thickness)) for layer in layers) / MM:.2f}-"
                            f"{max(float(np.max(layer.thickness)) for layer in layers) / MM:.2f} mm thick"))
    if not passed:
        findings.append(Finding("reach", False, str(no_placement(problem, part, failures))))
        return done()
    top = "the helix's last turn" if any(layer.helical for layer in layers) else "the top layer of each region"
    findings.append(Finding("reach", True, f"{top} planned alone at yaw {values['yaw']:.1f} deg: reached and clear"
                            + "".join(f"; before, at yaw {yaw:.1f} deg: {exc}" for yaw, exc in failures
                                      if not isinstance(exc, InvalidInput))))
    return done()


def placement_text(yaw: float, placed: Part, radius: float, failures) -> str:
    reach = float(np.max(np.linalg.norm(placed.mesh.vertices[:, :2], axis=1)))
    tried = "".join(f" (yaw {y:.1f} deg: {exc})" for y, exc in failures if isinstance(exc, InvalidInput))
    return (f"yaw {yaw:.1f} deg, the footprint within {reach / MM:.1f} mm of the plate centre (radius "
            f"{radius / MM:.1f} mm){tried}")


def preflight_text(s: dict) -> str:
    """The summary as a user reads it: the figures, then each check."""
    lines = [f"check of {s['problem']} ({s['source']}): part {s['part']}, {s['material']} at {s['feed_ipm']:g} ipm, "
             f"{s['mode']}, on cell {s['cell']}"]
    if s["nominal_speed_mm_s"] is not None:
        lines.append(f"  nominal torch speed {s['nominal_speed_mm_s']:.2f} mm/s ({s['nominal_from']}); caps "
                     f"{s['speed_caps_mm_s'][0]:.2f}-{s['speed_caps_mm_s'][1]:.2f} mm/s; a layer {s['thickness_range_mm'][0]:.2f}-"
                     f"{s['thickness_range_mm'][1]:.2f} mm thick (layer_height_mm {s['layer_height_mm']:g}, "
                     f"{s['base_layers']} base layer{'' if s['base_layers'] == 1 else 's'} of {s['base_layer_height_mm']:g} mm)")
    if s["layer_thickness_mm"] is not None:
        lines.append(f"  sliced: {s['layers']} layers, {s['passes']} passes ({s['planned_passes']} planned), "
                     f"{s['layer_thickness_mm'][0]:.2f}-{s['layer_thickness_mm'][1]:.2f} mm thick; bead width "
                     f"{s['bead_width_mm']:g} mm")
        if not s["corners"]:
            lines.append("  corners: none (no turn of 40 deg or more within a few bead widths)")
        for c in s["corners"]:
            levels = f"layer {c['levels'][0]}" if c["levels"][0] == c["levels"][1] else f"layers {c['levels'][0]}-{c['levels'][1]}"
            how = {"blended": f"blended on an arc of {c['radius_mm']:.1f} mm radius, within {s['corner_deviation_mm']:.2f} mm "
                              f"of the corner (corner_deviation_ratio x bead width)",
                   "stop-turn-go": "stop-turn-go: the pass ends at the corner and the next starts there",
                   "sharp": "sharp (corner_deviation_ratio 0): the torch turns on the spot"}[c["how"]]
            rule = f"stop_turn_deg {s['stop_turn_deg']:g}" if s["stop_turn_deg"] is not None else "stop_turn_deg not set"
            lines.append(f"  corners: {c['per_layer']} a layer turning {c['turn_deg']:.0f} deg ({levels}): {how} ({rule})")
    lines.append(f"  simulation: {s['simulation']}")
    for name, c in s["checks"].items():
        mark = {True: "ok", False: "FAILED", None: "-"}[c["held"]]
        lines.append(f"{mark:>6} {name}: {c['found']}")
    lines.append(f"{'all checks hold' if s['holds'] else 'a check failed'} ({s['time_s']:.1f} s)")
    return "\n".join(lines)
