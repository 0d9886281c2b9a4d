"""The documentation a new user reads holds (issue 25, item 7): its tables are the library's and the bundled
files' (nothing hand-copied that can drift), and the worked example runs exactly as written."""

import re
import shlex
from pathlib import Path

import pytest
import yaml

from waamopt.cli import main
from waamopt.process import material_library
from waamopt.resources import bundled_names, data_path

DOCS = Path(__file__).resolve().parent.parent / "docs"


def library_rows() -> list[str]:
    """docs/materials.md's table rows as the library gives them."""
    rows = []
    for name, material in material_library().items():
        for m in material.models:
            lo, hi = m.height_range_mm()
            rows.append(f"| {name} | {m.feed_ipm:g} | {m.a:.4f} | {m.b:.4f} | {m.v_min_mm_s:g}-{m.v_max_mm_s:g} | "
                        f"{lo:.2f}-{hi:.2f} |")
    return rows


def test_the_materials_table_is_the_library():
    """Which wire and feed rate has a deposition model: the table in docs/materials.md, row for row the
    bundled library (if this fails, paste `library_rows()` into the table)."""
    text = (DOCS / "materials.md").read_text()
    header = "| material | feed (ipm) | a | b | identified speeds (mm/s) | layer height over them (mm) |\n|---|---|---|---|---|---|\n"
    assert header in text
    table = text.split(header, 1)[1].split("\n\n", 1)[0].splitlines()
    assert table == library_rows()
    for page in ("README.md", "docs/usage.md", "parts/README.md", "docs/worked_example.md"):  # a user finds it
        assert "docs/materials.md" in (DOCS.parent / page).read_text(), page


def test_the_scenarios_table_lists_every_bundled_scenario():
    """docs/simulation.md's table of scenarios: each bundled scenario file once, with its material; the worked
    example a new user reads names each of them."""
    example = (DOCS / "worked_example.md").read_text()
    assert [name for name in bundled_names("scenario") if f"`{name}`" not in example] == []
    text = (DOCS / "simulation.md").read_text()
    section = text.split("Bundled scenarios (`problems/scenarios/`):", 1)[1].split("\n\n", 2)[1]
    listed = re.findall(r"^\| `([\w-]+)\.yaml` \| (.+) \|$", section, re.MULTILINE)
    assert [name for name, _ in listed] and sorted(name for name, _ in listed) == bundled_names("scenario")
    for name, what in listed:
        material = yaml.safe_load(data_path("problems", "scenarios", f"{name}.yaml").read_text())["material"]
        assert material in what or {"ER4043": "aluminium", "ER70S-6": "steel"}[material] in what, (name, what)


def example_blocks(page: Path) -> list[tuple[str, str]]:
    """The fenced blocks of a page in order: (language, text)."""
    return re.findall(r"^```(\w+)\n(.*?)^```$", page.read_text(), re.MULTILINE | re.DOTALL)


@pytest.mark.slow
def test_the_worked_example_runs_as_written(tmp_path, monkeypatch, capsys):
    """docs/worked_example.md from an empty folder: its Python makes the STL, each YAML block is the file its
    first line names, each command exits 0, and the output shown after it is (line by line) in what it printed."""
    monkeypatch.chdir(tmp_path)
    blocks = example_blocks(DOCS / "worked_example.md")
    assert [lang for lang, _ in blocks] == ["python", "yaml", "yaml", "sh", "text", "sh", "text", "sh", "text"]
    printed = ""
    for lang, text in blocks:
        if lang == "python":
            exec(compile(text, "worked_example.md", "exec"), {})
        elif lang == "yaml":
            name = re.fullmatch(r"# (\S+\.yaml)", text.splitlines()[0]).group(1)
            Path(name).write_text(text)
        elif lang == "sh":
            for command in text.strip().splitlines():
                argv = shlex.split(command)
                assert argv[0] == "waamopt"
                assert main(argv[1:]) == 0, command
            captured = capsys.readouterr()
            printed = captured.out + captured.err
        else:  # the output the page shows
            lines = [line.strip() for line in printed.splitlines()]
            for shown in text.strip().splitlines():
                assert any(shown in line for line in lines), f"{shown!r} not in:\n{printed}"
    assert sorted(p.name for p in Path("plans/bracket/jobs").glob("*.JBI"))[:2] == ["BRACKET_ER4043_L000_SCAN.JBI",
                                                                                  "BRACKET_ER4043_L000_WELD.JBI"]


def test_the_corner_radius_the_docs_give_is_the_slicers():
    """'2.1 mm for a 90 deg corner of a 4 mm bead': corner_radius at 7/8 of corner_deviation_ratio (0.25) x 4 mm."""
    import math

    from waamopt.slicing.corners import SIMPLIFY, corner_radius

    radius = float(corner_radius(math.pi / 2, (1 - SIMPLIFY) * 0.25 * 4e-3))
    assert f"{radius / 1e-3:.1f} mm" == "2.1 mm"
    for page in ("parts/README.md", "docs/worked_example.md"):
        assert "2.1 mm" in (DOCS.parent / page).read_text() and "90 deg corner" in (DOCS.parent / page).read_text()
