"""Model files of tractors on the four-poster, and the matrices made from them.

Imports numpy, scipy and control (lazily); nothing of ``rigdrive``.
"""

from rig_models._linear import (
    COORDINATES,
    LinearRig,
    Mode,
    actuator_response,
    drive_frequency_response,
    force_input_model,
    gravity_load,
    hub_jacobians,
    linear_rig,
    pan_input_model,
    rig_modes,
    static_wheel_loads,
)
from rig_models._schema import (
    FRONT_WHEELS,
    GRAVITY,
    WHEELS,
    Actuator,
    Chassis,
    FrontAxle,
    ImplausibleModelError,
    LateralBar,
    ModelFileError,
    Rig,
    RigModel,
    Simulation,
    Wheel,
    check_plausibility,
    load_model,
    model_from_dict,
    model_to_dict,
    scale_parameters,
    shipped_models,
)

__all__ = [
    "COORDINATES", "FRONT_WHEELS", "GRAVITY", "WHEELS", "Actuator", "Chassis", "FrontAxle",
    "ImplausibleModelError", "LateralBar", "LinearRig", "Mode", "ModelFileError", "Rig",
    "RigModel", "Simulation", "Wheel", "actuator_response", "check_plausibility",
    "drive_frequency_response", "force_input_model", "gravity_load", "hub_jacobians",
    "linear_rig", "load_model", "model_from_dict", "model_to_dict", "pan_input_model",
    "rig_modes", "scale_parameters", "shipped_models", "static_wheel_loads",
]
