"""Terrain modelling and labelling from demonstration (seed 000): gravity alignment, cell-height
patches, GESTALT statistics, labels, hyperparameter selection, model files, traversability maps."""

from terragp.terrain.gestalt import GESTALT_NAMES, gestalt_features
from terragp.terrain.gravity import aligned_transforms, imu_roll_pitch, roll_pitch_from_accel
from terragp.terrain.labels import LabelConfig, LabelledPoses, label_demonstration
from terragp.terrain.logfile import load_demonstration, save_demonstration
from terragp.terrain.maps import TraversabilityMap, traversability_map
from terragp.terrain.model import (
    TraversabilityModel,
    load_traversability_model,
    save_traversability_model,
)
from terragp.terrain.patches import (
    PatchConfig,
    PatchSet,
    build_patch_set,
    extract_patches,
    global_points,
)
from terragp.terrain.selection import select_hyperparameters

__all__ = [
    "GESTALT_NAMES",
    "LabelConfig",
    "LabelledPoses",
    "PatchConfig",
    "PatchSet",
    "TraversabilityMap",
    "TraversabilityModel",
    "aligned_transforms",
    "build_patch_set",
    "extract_patches",
    "gestalt_features",
    "global_points",
    "imu_roll_pitch",
    "label_demonstration",
    "load_demonstration",
    "load_traversability_model",
    "roll_pitch_from_accel",
    "save_demonstration",
    "save_traversability_model",
    "select_hyperparameters",
    "traversability_map",
]
