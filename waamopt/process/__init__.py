"""The process: deposition models ln(dh_mm) = a ln(v_mm_s) + b per material and feed rate, the bundled
material library (materials/*.yaml), and identification of new models from measured layers."""

from .deposition import (
    DepositionModel,
    Material,
    MaterialFileError,
    deposition_model,
    get_material,
    list_materials,
    load_material,
    material_library,
    save_model,
)
from .identification import (
    IdentificationSchedule,
    fit_deposition_model,
    fit_from_schedule,
    identification_schedule,
)

__all__ = [
    "DepositionModel",
    "IdentificationSchedule",
    "Material",
    "MaterialFileError",
    "deposition_model",
    "fit_deposition_model",
    "fit_from_schedule",
    "get_material",
    "identification_schedule",
    "list_materials",
    "load_material",
    "material_library",
    "save_model",
]
