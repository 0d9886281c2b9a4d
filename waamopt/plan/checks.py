"""Whether a written plan holds: its jobs replay clean, its torch keeps its commanded speed, its joints keep a
margin to their limits (the floors are the problem file's `acceptance:`). A check that does not hold fails
the plan (`waamopt plan` exits 1) unless the user accepts it by name (`acceptance.accept`, `--accept`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

from ..errors import InvalidInput
from ..problem import CHECK_NAMES, AcceptanceSpec


@dataclass(frozen=True)
class Check:
    """One check of a plan: whether it held (None: not run, e.g. no jobs written), whether the user accepted
    it, and what was found, in words."""

    name: str
    held: Optional[bool]
    accepted: bool
    found: str

    @property
    def fails(self) -> bool:
        return self.held is False and not self.accepted

    def as_json(self) -> dict:
        return {"held": self.held, "accepted": self.accepted, "found": self.found}


def accepted_checks(acceptance: AcceptanceSpec, extra: Sequence[str] = ()) -> frozenset:
    """The checks the user accepts: the problem file's and those given on the command line (InvalidInput for
    an unknown name)."""
    unknown = sorted(set(extra) - set(CHECK_NAMES))
    if unknown:
        raise InvalidInput(f"--accept: unknown check(s) {', '.join(unknown)} (one of {', '.join(CHECK_NAMES)})")
    return frozenset(acceptance.accept) | frozenset(extra)


def plan_checks(summary: dict, acceptance: AcceptanceSpec, accepted: frozenset) -> list[Check]:
    """The checks of a plan from its summary (`Plan.summary`, with "replay" when its jobs were replayed)."""
    replay = summary.get("replay")
    if replay is None:
        replayed = Check("replay", None, "replay" in accepted, "not run (no jobs written)")
    elif "error" in replay:
        replayed = Check("replay", False, "replay" in accepted, f"the jobs could not be replayed: {replay['error']}")
    else:
        problems = replay.get("problems", [])
        replayed = Check("replay", not problems, "replay" in accepted,
                         "clean" if not problems else f"{len(problems)} problem(s) in the replay of the jobs (first: "
                                                      f"{problems[0]}; all in summary.json \"replay\")")
    slow = summary.get("torch_slowdowns", [])
    slowed = Check("torch_slowdown", not slow, "torch_slowdown" in accepted,
                   f"the torch keeps within {acceptance.max_torch_slowdown:.0%} of its command" if not slow else
                   f"{len(slow)} weld pass(es) slow the torch more than {acceptance.max_torch_slowdown:.0%} below its "
                   f"command (first: {slowdown_text(slow[0])})")
    margins = summary.get("joint_limit_margin_deg", {})
    joint, margin = min(margins.items(), key=lambda item: item[1]) if margins else (None, float("inf"))
    floor = acceptance.min_joint_margin_deg
    kept = Check("joint_margin", margin >= floor, "joint_margin" in accepted,
                 f"{joint} comes within {margin:.2f} deg of its limit (floor {floor:g} deg, "
                 "acceptance.min_joint_margin_deg)" if joint else "no motion")
    return [replayed, slowed, kept]


def slowdown_text(slow: dict) -> str:
    """A torch slowdown of the summary in words: where (layer, pass, point, time), how slow, the corner's turn
    and the stop_turn_deg that welds it stop-turn-go."""
    x, y, z = slow["at_mm"]
    where = f"layer {slow['level']} region {slow['region']} (pass {slow['layer']})"
    text = (f"{where}: the torch slows to {slow['speed_mm_s']:.2f} of {slow['command_mm_s']:.2f} mm/s at "
            f"t = {slow['t_s']:.2f} s of the weld near ({x:.1f}, {y:.1f}, {z:.1f}) mm")
    turn = slow.get("turn_deg")
    if turn is None:
        return text
    return (f"{text}, a corner turning {turn:.0f} deg that the cell cannot turn through at the weld speed (the "
            f"bead grows there): stop_turn_deg: {slow['stop_turn_deg']:g} in the part file welds it stop-turn-go")


def failures_text(checks: Sequence[Check]) -> list[str]:
    """One line per check that fails the plan."""
    return [f"{c.name}: {c.found} (accept it with --accept {c.name} or acceptance.accept in the problem file)"
            for c in checks if c.fails]
