"""The deposition model  ln(dh) = a ln(v) + b  and the material library it is read from.

Units are the literature's, and every name says them: dh in mm (height one layer deposits), v in mm/s
(torch travel speed relative to the part), natural log, feed rate in inches per minute (ipm, as the welder
is set). So b = ln(dh at 1 mm/s, in mm) and a (dimensionless, < 0) is the slope in log-log space:

    forward  dh = e^b v^a          inverse  v = (dh / e^b)^(1/a)

A model is valid on the speed range it was identified on (about 2-20 mm/s); queries outside it are errors
unless the caller asks for extrapolation.

A material file (YAML) holds one material and its models, one per feed rate::

    material: ER4043
    description: aluminium wire            # optional
    source: where the numbers come from    # optional
    speed_range_mm_s: [2.0, 20.0]          # default range of every entry (optional if each entry has one)
    feed_rates:
      - feed_ipm: 100
        a: -0.62015                        # < 0: height decreases with speed
        b: 1.84913                         # ln(mm)
        rmse_mm: 0.27                      # optional: fit RMSE in height space
        speed_range_mm_s: [2.0, 20.0]      # optional: overrides the file's range
        covariance_ab: [[var_a, cov_ab], [cov_ab, var_b]]   # optional: of the estimates (a, b)
        n_points: 20                       # optional: number of points the fit used

The bundled library is `waamopt/process/materials/*.yaml`. A user's own files (same format) extend it:
pass their paths (files or directories of files) as `library=`; a user's entry replaces a bundled entry of
the same material and feed rate, and the first user path wins over later ones.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Optional, Sequence, Union

import numpy as np
import yaml
from pydantic import Field, field_validator, model_validator

from ..errors import InvalidInput, MaterialFileError
from ..files import write_atomically
from ..specfile import KeyedError, StrictModel, read_mapping, validate
from ..units import MM, frozen_array

PathLike = Union[str, os.PathLike]
Library = Union[PathLike, Iterable[PathLike], None]

BUNDLED_DIR = Path(__file__).resolve().parent / "materials"
FEED_TOL_IPM = 1e-6  # two feed rates closer than this are the same entry
RANGE_RTOL = 1e-9  # relative slack at the ends of a range, so round trips at the boundary stay valid
_SYMMETRY_TOL = 1e-12
_SUFFIXES = (".yaml", ".yml")


def _fmt(x: float) -> str:
    return f"{x:.6g}"


# ----------------------------------------------------------------------------------------------------------
# the model


@dataclass(frozen=True, eq=False)
class DepositionModel:
    """ln(dh_mm) = a ln(v_mm_s) + b for one material at one wire feed rate, valid on [v_min, v_max] mm/s.

    rmse_mm: fit RMSE in height space (mm), if known; covariance_ab: 2x2 covariance of the estimates (a, b),
    if known; n_points: number of measurements the fit used, if known; source: where it was read from.
    """

    material: str
    feed_ipm: float
    a: float
    b: float
    v_min_mm_s: float
    v_max_mm_s: float
    rmse_mm: Optional[float] = None
    covariance_ab: Optional[np.ndarray] = None
    n_points: Optional[int] = None
    source: str = ""

    def __post_init__(self):
        where = f"deposition model {self.material} at {self.feed_ipm} ipm"
        numbers = {name: float(getattr(self, name)) for name in ("feed_ipm", "a", "b", "v_min_mm_s", "v_max_mm_s")}
        for name, value in numbers.items():
            if not math.isfinite(value):
                raise InvalidInput(f"{where}: {name} = {value} is not finite")
            object.__setattr__(self, name, value)
        if numbers["feed_ipm"] <= 0:
            raise InvalidInput(f"{where}: feed_ipm must be > 0")
        if numbers["a"] >= 0:
            raise InvalidInput(f"{where}: a = {_fmt(numbers['a'])} must be < 0 (height must decrease with speed)")
        if not 0 < numbers["v_min_mm_s"] < numbers["v_max_mm_s"]:
            raise InvalidInput(
                f"{where}: speed range {numbers['v_min_mm_s']}..{numbers['v_max_mm_s']} mm/s must satisfy 0 < v_min < v_max"
            )
        if self.rmse_mm is not None:
            rmse = float(self.rmse_mm)
            if not (math.isfinite(rmse) and rmse >= 0):
                raise InvalidInput(f"{where}: rmse_mm = {rmse} must be finite and >= 0")
            object.__setattr__(self, "rmse_mm", rmse)
        if self.covariance_ab is not None:
            cov = frozen_array(self.covariance_ab)
            problem = _covariance_problem(cov)
            if problem:
                raise InvalidInput(f"{where}: covariance_ab {problem}")
            object.__setattr__(self, "covariance_ab", cov)
        if self.n_points is not None:
            if int(self.n_points) != self.n_points or self.n_points < 3:
                raise InvalidInput(f"{where}: n_points = {self.n_points} must be an integer >= 3")
            object.__setattr__(self, "n_points", int(self.n_points))

    # --- ranges -------------------------------------------------------------------------------------------

    @property
    def speed_range_mm_s(self) -> tuple[float, float]:
        """(v_min, v_max) mm/s: the identified speed range."""
        return (self.v_min_mm_s, self.v_max_mm_s)

    def height_range_mm(self) -> tuple[float, float]:
        """(dh_min, dh_max) mm: the heights the identified speed range produces (dh_min at v_max)."""
        return (float(self._forward(self.v_max_mm_s)), float(self._forward(self.v_min_mm_s)))

    @property
    def standard_errors(self) -> Optional[tuple[float, float]]:
        """(se_a, se_b) from the covariance, or None if the model has none."""
        if self.covariance_ab is None:
            return None
        return (float(np.sqrt(self.covariance_ab[0, 0])), float(np.sqrt(self.covariance_ab[1, 1])))

    def overlapped(self, stepover: float) -> "DepositionModel":
        """The layer height of beads laid side by side `stepover` bead widths apart (0, 1]: the cross-section
        a single-bead wall gets spreads over the step instead of the bead width, so dh / stepover, i.e.
        b - ln(stepover) (the same model for stepover 1)."""
        if not 0 < stepover <= 1:
            raise InvalidInput(f"deposition model {self.material}: stepover {stepover} must be in (0, 1]")
        if stepover == 1:
            return self
        return replace(self, b=self.b - math.log(stepover), covariance_ab=self.covariance_ab,
                       source=f"{self.source} (beads {stepover:g} bead widths apart)")

    def bead_speed(self, height: float, stepover: float = 1.0) -> float:
        """Torch speed (m/s) at which beads `stepover` bead widths apart lay a layer `height` (m) thick (the
        overlapped model; extrapolated past the identified range: the caller checks its caps)."""
        return float(self.overlapped(stepover).speed_mm_s(height / MM, extrapolate=True)) * MM

    # --- evaluation ---------------------------------------------------------------------------------------

    def height_mm(self, speed_mm_s, extrapolate: bool = False):
        """Deposited height dh (mm) at torch speed v (mm/s); array in -> array out, scalar in -> float."""
        v = self._checked(speed_mm_s, "speed", "mm/s", self.speed_range_mm_s, extrapolate)
        return self._out(self._forward(v), speed_mm_s)

    def speed_mm_s(self, height_mm, extrapolate: bool = False):
        """Torch speed v (mm/s) that deposits height dh (mm); array in -> array out, scalar in -> float."""
        dh = self._checked(height_mm, "height", "mm", self.height_range_mm(), extrapolate)
        v = np.exp((np.log(dh) - self.b) / self.a)
        if not extrapolate:  # inputs within RANGE_RTOL of an end map onto the end, never past it
            v = np.clip(v, self.v_min_mm_s, self.v_max_mm_s)
        return self._out(v, height_mm)

    def height_slope(self, speed_mm_s, extrapolate: bool = False):
        """d(dh)/dv at v (mm per mm/s, i.e. s): a e^b v^(a-1), < 0. Same shapes and checks as height_mm."""
        v = self._checked(speed_mm_s, "speed", "mm/s", self.speed_range_mm_s, extrapolate)
        return self._out(self.a * self._forward(v) / v, speed_mm_s)

    def _forward(self, v):
        return np.exp(self.b + self.a * np.log(v))

    @staticmethod
    def _out(values, like):
        return float(values) if np.ndim(like) == 0 else values

    def _checked(self, values, what: str, unit: str, bounds: tuple[float, float], extrapolate: bool) -> np.ndarray:
        where = f"{self.material} at {_fmt(self.feed_ipm)} ipm"
        try:
            x = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInput(f"{where}: {what} must be a number or an array of numbers in {unit}, got {values!r}") from None
        bad = ~np.isfinite(x) | (x <= 0)
        if bad.any():
            raise InvalidInput(f"{where}: {what} must be finite and > 0 {unit}, got {_first(x, bad, unit)}")
        if not extrapolate:
            lo, hi = bounds
            out = (x < lo * (1 - RANGE_RTOL)) | (x > hi * (1 + RANGE_RTOL))
            if out.any():
                span = "the identified range" if what == "speed" else (
                    f"the range the identified speeds {_fmt(self.v_min_mm_s)}..{_fmt(self.v_max_mm_s)} mm/s give,"
                )
                raise InvalidInput(
                    f"{where}: {what} {_first(x, out, unit)} is outside {span} {_fmt(lo)}..{_fmt(hi)} {unit} "
                    "(pass extrapolate=True to evaluate the model outside it)"
                )
        return x


def _first(x: np.ndarray, mask: np.ndarray, unit: str) -> str:
    """The first flagged value with its unit, and for arrays its index and how many others are flagged."""
    if x.ndim == 0:
        return f"{_fmt(float(x))} {unit}"
    index = tuple(int(i) for i in np.argwhere(mask)[0])
    at = index[0] if len(index) == 1 else index
    more = f", and {int(mask.sum()) - 1} more" if mask.sum() > 1 else ""
    return f"{_fmt(float(x[index]))} {unit} (at index {at}{more})"


def _covariance_problem(cov: np.ndarray) -> str:
    if cov.shape != (2, 2):
        return f"must be 2x2, got shape {cov.shape}"
    if not np.all(np.isfinite(cov)):
        return "has a non-finite entry"
    if abs(cov[0, 1] - cov[1, 0]) > _SYMMETRY_TOL * max(1.0, float(np.abs(cov).max())):
        return f"is not symmetric ({cov[0, 1]} vs {cov[1, 0]})"
    if cov[0, 0] < 0 or cov[1, 1] < 0 or np.linalg.eigvalsh(cov).min() < -1e-12 * max(1.0, float(np.abs(cov).max())):
        return "is not positive semidefinite"
    return ""


# ----------------------------------------------------------------------------------------------------------
# the material file format




def _check_range(value):
    if value is not None and not 0 < value[0] < value[1]:
        raise ValueError(f"range {list(value)} mm/s must satisfy 0 < v_min < v_max")
    return value


class FeedRateSpec(StrictModel):
    """One entry of `feed_rates`: the model at one wire feed rate."""

    feed_ipm: float = Field(gt=0)
    a: float
    b: float
    speed_range_mm_s: Optional[tuple[float, float]] = None
    rmse_mm: Optional[float] = Field(default=None, ge=0)
    covariance_ab: Optional[tuple[tuple[float, float], tuple[float, float]]] = None
    n_points: Optional[int] = Field(default=None, ge=3)

    @field_validator("a")
    @classmethod
    def _decreasing(cls, a):
        if a >= 0:
            raise ValueError(f"a = {a} must be < 0 (the model dh = e^b v^a must decrease with speed)")
        return a

    _range = field_validator("speed_range_mm_s")(_check_range)

    @field_validator("covariance_ab")
    @classmethod
    def _covariance(cls, cov):
        if cov is not None:
            problem = _covariance_problem(np.asarray(cov, dtype=float))
            if problem:
                raise ValueError(f"covariance {problem}")
        return cov


class MaterialSpec(StrictModel):
    """A material file: one material, a default speed range, and its models by feed rate."""

    material: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")
    description: str = ""
    source: str = ""
    speed_range_mm_s: Optional[tuple[float, float]] = None
    feed_rates: list[FeedRateSpec] = Field(min_length=1)

    _range = field_validator("speed_range_mm_s")(_check_range)

    @model_validator(mode="after")
    def _complete(self):
        seen: list[float] = []
        for i, entry in enumerate(self.feed_rates):
            if entry.speed_range_mm_s is None and self.speed_range_mm_s is None:
                raise KeyedError(f"feed_rates[{i}].speed_range_mm_s", "no speed range here and no file-level speed_range_mm_s")
            if any(abs(entry.feed_ipm - other) <= FEED_TOL_IPM for other in seen):
                raise KeyedError(f"feed_rates[{i}].feed_ipm", f"feed rate {_fmt(entry.feed_ipm)} ipm is listed twice")
            seen.append(entry.feed_ipm)
        return self


def _read_yaml(path: Path):
    return read_mapping(path, MaterialFileError)


def _validate(path: Path, data) -> MaterialSpec:
    if not isinstance(data, dict):
        raise MaterialFileError(path, "<top level>", "expected a mapping with keys material, feed_rates, ...")
    return validate(MaterialSpec, data, path, MaterialFileError)


@dataclass(frozen=True, eq=False)
class Material:
    """A material and its deposition models (one per feed rate, sorted by feed rate); `sources`: its files."""

    name: str
    models: tuple[DepositionModel, ...]
    description: str = ""
    sources: tuple[str, ...] = ()

    @property
    def feed_rates_ipm(self) -> tuple[float, ...]:
        return tuple(m.feed_ipm for m in self.models)

    def model(self, feed_ipm: float) -> DepositionModel:
        """The model at this feed rate (ipm); an unknown feed rate is an error listing the known ones."""
        for m in self.models:
            if abs(m.feed_ipm - float(feed_ipm)) <= FEED_TOL_IPM:
                return m
        known = ", ".join(_fmt(f) for f in self.feed_rates_ipm)
        raise InvalidInput(
            f"no deposition model for {self.name} at {_fmt(float(feed_ipm))} ipm; feed rates known: {known} ipm "
            f"(from {', '.join(self.sources)})"
        )


def load_material(path: PathLike) -> Material:
    """Read and validate one material file; errors name the file and the key."""
    path = Path(path)
    spec = _validate(path, _read_yaml(path))
    models = []
    for entry in spec.feed_rates:
        lo, hi = entry.speed_range_mm_s or spec.speed_range_mm_s
        models.append(
            DepositionModel(
                material=spec.material,
                feed_ipm=entry.feed_ipm,
                a=entry.a,
                b=entry.b,
                v_min_mm_s=lo,
                v_max_mm_s=hi,
                rmse_mm=entry.rmse_mm,
                covariance_ab=entry.covariance_ab,
                n_points=entry.n_points,
                source=str(path),
            )
        )
    models.sort(key=lambda m: m.feed_ipm)
    return Material(spec.material, tuple(models), spec.description, (str(path),))


# ----------------------------------------------------------------------------------------------------------
# the library: bundled files extended by the user's


def _files(entry: PathLike) -> list[Path]:
    path = Path(entry)
    if path.is_dir():
        return sorted(p for p in path.iterdir() if p.suffix.lower() in _SUFFIXES and p.is_file())
    if path.is_file():
        return [path]
    raise InvalidInput(f"material library: {path} is neither a material file nor a directory")


def _entries(library: Library) -> list[PathLike]:
    if library is None:
        return []
    if isinstance(library, (str, os.PathLike)):
        return [library]
    return list(library)


@lru_cache(maxsize=1)
def _bundled() -> tuple[Material, ...]:
    return tuple(load_material(p) for p in _files(BUNDLED_DIR))


def _merge(materials: Sequence[Material]) -> dict[str, Material]:
    """Merge by material name (case-insensitive) and feed rate; earlier materials win."""
    merged: dict[str, Material] = {}
    for mat in materials:
        key = mat.name.upper()
        if key not in merged:
            merged[key] = mat
            continue
        have = merged[key]
        new = [m for m in mat.models if all(abs(m.feed_ipm - h.feed_ipm) > FEED_TOL_IPM for h in have.models)]
        models = tuple(sorted(have.models + tuple(new), key=lambda m: m.feed_ipm))
        merged[key] = Material(have.name, models, have.description or mat.description, have.sources + mat.sources)
    return {m.name: m for m in merged.values()}


def material_library(library: Library = None) -> dict[str, Material]:
    """All materials: the user's files (`library`: files and/or directories, earlier wins) over the bundled ones."""
    user = [load_material(f) for entry in _entries(library) for f in _files(entry)]
    return dict(sorted(_merge(user + list(_bundled())).items()))


def list_materials(library: Library = None) -> dict[str, tuple[float, ...]]:
    """Material name -> the feed rates (ipm) that have a model."""
    return {name: mat.feed_rates_ipm for name, mat in material_library(library).items()}


def get_material(material: str, library: Library = None) -> Material:
    """One material by name (case-insensitive); an unknown name is an error listing the known ones."""
    materials = material_library(library)
    for name, mat in materials.items():
        if name.upper() == str(material).upper():
            return mat
    where = "bundled library" + (f" + {', '.join(str(e) for e in _entries(library))}" if library is not None else "")
    raise InvalidInput(f"unknown material {material!r}; known: {', '.join(materials)} ({where})")


def deposition_model(material: str, feed_ipm: float, library: Library = None) -> DepositionModel:
    """The model of `material` at `feed_ipm` (ipm) from the bundled library, extended by `library` paths."""
    return get_material(material, library).model(feed_ipm)


# ----------------------------------------------------------------------------------------------------------
# writing a model into a material file


def _entry_dict(model: DepositionModel) -> dict:
    feed = int(model.feed_ipm) if float(model.feed_ipm).is_integer() else model.feed_ipm
    entry: dict = {"feed_ipm": feed, "a": float(model.a), "b": float(model.b)}
    entry["speed_range_mm_s"] = [float(model.v_min_mm_s), float(model.v_max_mm_s)]
    if model.rmse_mm is not None:
        entry["rmse_mm"] = float(model.rmse_mm)
    if model.covariance_ab is not None:
        entry["covariance_ab"] = [[float(x) for x in row] for row in model.covariance_ab]
    if model.n_points is not None:
        entry["n_points"] = int(model.n_points)
    return entry


def save_model(model: DepositionModel, path: PathLike) -> Path:
    """Add `model` to the material file at `path` (replacing its feed rate if present), or create the file.

    The existing file must be valid and for the same material. The new text is validated, written to a
    temporary file in the same directory and moved over the old one with os.replace, so the file is
    either the old one or the new one, never half-written. Comments in an existing file are not kept.
    """
    path = Path(path)
    if path.exists():
        data = _read_yaml(path)
        spec = _validate(path, data)
        if spec.material.upper() != model.material.upper():
            raise MaterialFileError(path, "material", f"file is for {spec.material!r}, model is for {model.material!r}")
        kept = [e for e, s in zip(data["feed_rates"], spec.feed_rates) if abs(s.feed_ipm - model.feed_ipm) > FEED_TOL_IPM]
        data["feed_rates"] = sorted(kept + [_entry_dict(model)], key=lambda e: float(e["feed_ipm"]))
        mode = path.stat().st_mode & 0o777
    else:
        data = {"material": model.material, "feed_rates": [_entry_dict(model)]}
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=110)
    _validate(path, yaml.safe_load(text))  # never write what cannot be read back
    write_atomically(path, text, mode)
    return path


__all__ = [
    "BUNDLED_DIR",
    "DepositionModel",
    "FeedRateSpec",
    "Material",
    "MaterialFileError",
    "MaterialSpec",
    "deposition_model",
    "get_material",
    "list_materials",
    "load_material",
    "material_library",
    "save_model",
]
