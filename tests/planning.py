"""Problem files for tests: the bundled problems with fast settings (a few layers)."""

from pathlib import Path
from typing import Optional

import yaml

from waamopt.resources import data_path


def fast_problem(tmp_path: Path, name: str = "wall_er4043", max_layers: int = 2, **changes) -> Path:
    """A copy of a bundled problem planning only its first `max_layers` layers; changes as section__key=value
    (e.g. process__torch_speed_mm_s=9.0)."""
    data = yaml.safe_load(data_path("problems", f"{name}.yaml").read_text())
    data["part"] = str(data_path("parts", Path(data["part"]).name))
    data.setdefault("planning", {})["max_layers"] = max_layers
    for key, value in changes.items():
        section, field = key.split("__")
        data.setdefault(section, {})[field] = value
    path = Path(tmp_path) / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def short_tube_problem(folder: Path, layers: int) -> Path:
    """The bundled cylinder problem on a tube only `layers` x 1.8 mm tall (2 base layers, the rest helix
    turns), on the multi-turn cell variant: continuous mode at test cost."""
    from meshes import tube_mesh

    folder = Path(folder)
    mesh = tube_mesh(height=0.0018 * layers)
    mesh.apply_scale(1e3)
    mesh.export(folder / "tube.stl")
    spec = yaml.safe_load(data_path("parts", "cylinder.yaml").read_text())
    spec.update(name="short_tube", mesh="tube.stl")
    (folder / "tube.yaml").write_text(yaml.safe_dump(spec))
    problem = yaml.safe_load(data_path("problems", "cylinder_er4043.yaml").read_text())
    problem.update(part=str(folder / "tube.yaml"), cell=str(data_path("cell", "rpi_testbed_multiturn.yaml")))
    (folder / "problem.yaml").write_text(yaml.safe_dump(problem))
    return folder / "problem.yaml"


def polygon_tube_problem(folder: Path, sides: int, height: float, **part_keys) -> Path:
    """The bundled square tube problem on a `sides`-gon tube (40 mm across, 4 mm wall) `height` (m) tall,
    the part spec changed by part_keys (e.g. stop_turn_deg=100)."""
    from meshes import polygon_tube_mesh

    folder = Path(folder)
    mesh = polygon_tube_mesh(sides, width=0.040, wall=0.004, height=height)
    mesh.apply_scale(1e3)
    mesh.export(folder / "tube.stl")
    spec = yaml.safe_load(data_path("parts", "square_tube.yaml").read_text())
    spec.update(name=f"tube_{sides}", mesh="tube.stl", **part_keys)
    (folder / "tube.yaml").write_text(yaml.safe_dump(spec))
    problem = yaml.safe_load(data_path("problems", "square_tube_er4043.yaml").read_text())
    problem.update(name=f"tube_{sides}", part=str(folder / "tube.yaml"))
    (folder / "problem.yaml").write_text(yaml.safe_dump(problem))
    return folder / "problem.yaml"


def tall_wall_problem(folder: Path, height_mm: float, **changes) -> Path:
    """The bundled wall problem on a wall `height_mm` tall (the paper's 65 x 4 mm section); changes to the
    problem as section__key=value (e.g. placement__yaw_deg=0)."""
    from meshes import wall_mesh

    return mesh_problem(folder, wall_mesh(height=height_mm * 1e-3), f"wall_{height_mm:g}mm", **changes)


def mesh_problem(folder: Path, mesh, name: str, part_keys: Optional[dict] = None, **changes) -> Path:
    """The bundled wall problem (and part spec, changed by part_keys) on another mesh (m); changes to the
    problem as section__key=value."""
    folder = Path(folder)
    mesh = mesh.copy()
    mesh.apply_scale(1e3)
    mesh.export(folder / f"{name}.stl")
    spec = yaml.safe_load(data_path("parts", "wall.yaml").read_text())
    spec.update(name=name, mesh=f"{name}.stl", **(part_keys or {}))
    (folder / f"{name}.yaml").write_text(yaml.safe_dump(spec))
    problem = yaml.safe_load(data_path("problems", "wall_er4043.yaml").read_text())
    problem.update(name=name, part=str(folder / f"{name}.yaml"))
    for key, value in changes.items():
        section, field = key.split("__")
        problem.setdefault(section, {})[field] = value
    (folder / "problem.yaml").write_text(yaml.safe_dump(problem))
    return folder / "problem.yaml"
