"""Terrain modelling and labelling from demonstration (seed 000): gravity alignment, cell-height
patches, GESTALT statistics, labels, traversability maps."""

from terragp.terrain.gestalt import GESTALT_NAMES, gestalt_features
from terragp.terrain.gravity import aligned_transforms, imu_roll_pitch, roll_pitch_from_accel
from terragp.terrain.labels import LabelConfig, LabelledPoses, label_demonstration
from terragp.terrain.logfile import load_demonstration, save_demonstration
from terragp.terrain.maps import TraversabilityMap, traversability_map
from terragp.terrain.patches import (
    PatchConfig,
    PatchSet,
    build_patch_set,
    extract_patches,
    global_points,
)

__all__ = [
    "GESTALT_NAMES",
    "LabelConfig",
    "LabelledPoses",
    "PatchConfig",
    "PatchSet",
    "TraversabilityMap",
    "aligned_transforms",
    "build_patch_set",
    "extract_patches",
    "gestalt_features",
    "global_points",
    "imu_roll_pitch",
    "label_demonstration",
    "load_demonstration",
    "roll_pitch_from_accel",
    "save_demonstration",
    "traversability_map",
]
