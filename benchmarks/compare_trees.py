"""Two source trees of waamopt side by side on the bundled problems: does a change of structure keep every plan
(the same jobs byte for byte, dates aside; the same trajectories, layers and summary, timings aside) and is
planning as fast?

Run by hand:  python benchmarks/compare_trees.py --base /path/to/old/checkout [--new .] [--problems ...]
              [--repeats 1] [--out benchmarks/results/compare_trees.json]
(an old checkout: `git worktree add /tmp/base <commit>`). For each problem and repeat, the two trees plan it
one after the other in fresh processes (`python -m waamopt.cli plan NAME --out DIR` with PYTHONPATH set to the
tree), so both see the same load; the planning time is summary.json's timings_s.total (planning only, the
writing of the folder not included).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from common import write_results

ROOT = Path(__file__).resolve().parents[1]
IGNORED = ("timings_s", "cell_file")  # what differs between two runs of the same plan (or two checkouts)


def plan_with(tree: Path, problem: str, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run([sys.executable, "-m", "waamopt.cli", "plan", problem, "--out", str(out), "--quiet",
                           "--force"], cwd=tree, env=env, capture_output=True, text=True)
    if done.returncode not in (0, 1):
        raise SystemExit(f"{tree}: plan {problem} failed ({done.returncode}): {done.stderr[-2000:]}")
    return json.loads((out / "summary.json").read_text())


def comparable(summary: dict) -> dict:
    s = {k: v for k, v in summary.items() if k not in IGNORED}
    s["solver"] = {k: v for k, v in s.get("solver", {}).items() if not k.endswith("_s")}
    if isinstance(s.get("replay"), dict):
        s["replay"] = {k: v for k, v in s["replay"].items() if k not in ("replay_time_s", "folder")}
    return s


def same_files(a: Path, b: Path, pattern: str, strip=lambda data: data) -> bool:
    fa, fb = sorted(a.glob(pattern)), sorted(b.glob(pattern))
    return [f.name for f in fa] == [f.name for f in fb] and all(strip(x.read_bytes()) == strip(y.read_bytes())
                                                                 for x, y in zip(fa, fb))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", type=Path, required=True, help="the old source tree (a checkout)")
    parser.add_argument("--new", type=Path, default=ROOT, help="the new source tree (default: this checkout)")
    parser.add_argument("--problems", nargs="+", default=None, help="bundled problem names (default: all)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON here")
    args = parser.parse_args()
    problems = args.problems or sorted(p.stem for p in (ROOT / "problems").glob("*.yaml"))
    undated = lambda data: re.sub(rb"///DATE [^\r\n]*", b"", data)
    rows, ratios = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in problems:
            times = {"base": [], "new": []}
            for r in range(args.repeats):
                for side, tree in (("base", args.base), ("new", args.new)):
                    summary = plan_with(tree.resolve(), name, Path(tmp) / side / name)
                    times[side].append(summary["timings_s"]["total"])
            a, b = Path(tmp) / "base" / name, Path(tmp) / "new" / name
            sa, sb = (json.loads((p / "summary.json").read_text()) for p in (a, b))
            row = {"problem": name, "jobs": len(list((a / "jobs").glob("*.JBI"))),
                   "jobs_identical": same_files(a / "jobs", b / "jobs", "*.JBI", undated),
                   "trajectories_identical": same_files(a / "trajectories", b / "trajectories", "*.csv"),
                   "layers_identical": same_files(a, b, "layers.csv"),
                   "summary_identical": comparable(sa) == comparable(sb),
                   "cycle_time_s": [sa["cycle_time_s"], sb["cycle_time_s"]],
                   "plan_s_base": round(min(times["base"]), 3), "plan_s_new": round(min(times["new"]), 3)}
            row["ratio"] = round(row["plan_s_new"] / row["plan_s_base"], 3)
            ratios.append(row["ratio"])
            rows.append(row)
            print(json.dumps(row), flush=True)
    result = {"base": str(args.base), "new": str(args.new), "repeats": args.repeats, "load": os.getloadavg(),
              "all_identical": all(r["jobs_identical"] and r["trajectories_identical"] and r["layers_identical"]
                                   and r["summary_identical"] for r in rows),
              "geometric_mean_ratio": round(math.exp(sum(map(math.log, ratios)) / len(ratios)), 3), "rows": rows}
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}))
    if args.out:
        write_results(args.out, result)


if __name__ == "__main__":
    main()
