"""Problem files for tests: the bundled problems with fast settings (a few layers)."""

from pathlib import Path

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
