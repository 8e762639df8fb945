"""Configuration of bag processing: topics, frames, grid, labelling and motion settings.

One :class:`Config` (nested frozen dataclasses) holds every knob that turns a robot's bag into a
terragp log. It reads from and writes to YAML::

    terragp config dump > my.yaml        # the defaults, commented by section
    terragp traversability train --bag run.bag --config my.yaml --out model.npz

:func:`load_config` is strict: an unknown key (a typo) or a value of the wrong type is an error
that names the key, what was expected and the closest known key, never silently ignored.

Frames follow REP 103/105: ``base_link`` x forward, y left, z up; poses in ``odom``; camera
clouds usually in an optical frame (z forward, x right, y down). The camera extrinsic is
``T_base_camera``: it maps points in the cloud's frame into ``base_link``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from terragp._config_coerce import ConfigError, from_dict

__all__ = [
    "TopicsConfig",
    "FramesConfig",
    "JoyConfig",
    "CameraConfig",
    "TimingConfig",
    "PatchConfig",
    "LabelConfig",
    "MotionConfig",
    "Config",
    "ConfigError",
    "load_config",
    "dump_config",
    "config_from_dict",
    "config_to_dict",
    "override_config",
    "default_camera_extrinsic",
    "as_config",
    "LIMITS",
    "MAX_CONFIG_BYTES",
    "MAX_CONFIG_DEPTH",
]


def _mast_camera_rotation_xyzw(pitch_down_rad: float) -> tuple[float, float, float, float]:
    """Quaternion ``(x, y, z, w)`` of an optical frame looking forward and ``pitch_down_rad`` down.

    The optical frame has z forward, x right, y down; in ``base_link`` (x forward, y left, z up)
    its axes are x_opt = -y_base, y_opt = -z_base, z_opt = +x_base before the pitch.
    """
    r_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: opt axes
    c, s = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    r_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about +y: nose down
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(r_pitch @ r_opt).as_quat()  # (x, y, z, w)
    if q[3] < 0:  # the same rotation; w >= 0 reads better
        q = -q
    return tuple(round(float(v), 9) for v in q)  # type: ignore[return-value]


# A mast camera on a Grizzly-sized robot: 0.3 m ahead of base_link, 1.45 m up, looking forward
# and 24 degrees down (seed 000's Bumblebee XB3 on a mast, as terragp's simulated stereo camera;
# values to replace with your robot's).
_DEFAULT_CAMERA_TRANSLATION_M = (0.3, 0.0, 1.45)
_DEFAULT_CAMERA_PITCH_DOWN_RAD = math.radians(24.0)


@dataclass(frozen=True)
class TopicsConfig:
    """Topic names; any may be ``None`` (null in YAML): the bag has no such topic, and each
    command says what it cannot do without it. With ``odometry: null`` the poses come from the
    tf tree (``tf`` and ``tf_static``, frames in :class:`FramesConfig`); with ``joy: null``
    training takes its untraversable examples from weak labels (the GESTALT heuristic)."""

    clouds: str | None = "/camera/points"
    odometry: str | None = "/odom"
    imu: str | None = "/imu/data"
    joy: str | None = "/joy"
    cmd: str | None = "/cmd_vel"
    ground_truth: str | None = "/ground_truth/odom"
    tf: str | None = "/tf"
    tf_static: str | None = "/tf_static"


@dataclass(frozen=True)
class FramesConfig:
    """Frames of the tf tree (REP 105): poses are ``T_odom_base`` (``odom`` -> ``base``), read
    from ``nav_msgs/Odometry`` or, with ``topics.odometry: null``, chained through the tf tree
    (intermediate frames allowed) and interpolated at the cloud stamps."""

    odom: str = "odom"
    base: str = "base_link"


@dataclass(frozen=True)
class JoyConfig:
    """The operator's "untraversable" button: index into ``sensor_msgs/Joy.buttons``.

    Button meaning is per device (0 is "A" on an Xbox pad, "X"/cross on a PS4 pad); the rising
    edge (released -> pressed) is the event.
    """

    button: int = 0


@dataclass(frozen=True)
class CameraConfig:
    """Camera extrinsic ``T_base_camera`` (points in the cloud's frame -> ``base_link``).

    Give ``translation_m`` and ``rotation_xyzw`` (ROS quaternion order), or a full 4x4
    ``matrix`` (row-major nested lists), which then takes precedence. ``source`` chooses where
    the extrinsic comes from: ``"auto"`` (the bag's tf tree, ``topics.tf_static`` and
    ``topics.tf``, when it chains ``base_frame`` to the clouds' header frame, else these
    values), ``"config"`` (always these values), ``"tf_static"`` (the static transforms only;
    an error if they hold no chain) or ``"tf_tree"`` (static or dynamic transforms; an error
    if no chain). ``base_frame: null`` (default) means ``frames.base``. A cloud already in the
    base frame gets the identity in every case.
    """

    translation_m: tuple[float, float, float] = _DEFAULT_CAMERA_TRANSLATION_M
    rotation_xyzw: tuple[float, float, float, float] = field(
        default_factory=lambda: _mast_camera_rotation_xyzw(_DEFAULT_CAMERA_PITCH_DOWN_RAD)
    )
    matrix: tuple[tuple[float, ...], ...] | None = None
    source: Literal["auto", "config", "tf_static", "tf_tree"] = "auto"
    base_frame: str | None = None

    def __post_init__(self) -> None:
        _validate_camera(self)

    def extrinsic(self) -> np.ndarray:
        """Return ``T_base_camera`` as a (4, 4) float64 homogeneous transform."""
        if self.matrix is not None:
            return np.asarray(self.matrix, dtype=float).reshape(4, 4).copy()
        from scipy.spatial.transform import Rotation

        t = np.eye(4)
        t[:3, :3] = Rotation.from_quat(np.asarray(self.rotation_xyzw, dtype=float)).as_matrix()
        t[:3, 3] = self.translation_m
        return t


@dataclass(frozen=True)
class TimingConfig:
    """Time handling.

    ``odometry_tolerance_s``: a cloud needs an odometry sample within this time of its stamp.
    ``skip_clouds_without_odometry``: drop such clouds instead of failing.
    ``skip_empty_clouds``: drop clouds with no finite point instead of failing.
    ``use_header_stamps``: stamp messages by ``header.stamp`` (falling back to the bag's receive
    time when the header stamp is zero); ``False`` uses the receive time always.
    """

    odometry_tolerance_s: float = 0.1
    skip_clouds_without_odometry: bool = False
    skip_empty_clouds: bool = False
    use_header_stamps: bool = True


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{name} must be > 0, got {value!r}")


def _at_least(name: str, value: float, low: float) -> None:
    if not value >= low:
        raise ConfigError(f"{name} must be >= {low}, got {value!r}")


def _between(name: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    """Refuse ``value`` outside ``[low, high]`` (``(low, high]`` with ``low_open``), NaN and inf;
    the message states the limits."""
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bound = f"above {low:g} and at most {high:g}" if low_open else \
            f"between {low:g} and {high:g}"
        raise ConfigError(f"{name} must be {bound}, got {value!r}")


#: Limits of the settings (a typo such as n_cells: 100000 would otherwise allocate gigabytes).
LIMITS: dict[str, tuple[float, float]] = {
    "grid.n_cells": (2, 64),
    "grid.cell_size_m": (0.0, 10.0),
    "grid.min_points_per_cell": (1, 100_000),
    "grid.ground_offset_m": (-10.0, 10.0),
    "grid.history_frames": (1, 10_000),
    "labelling.pose_spacing_m": (0.0, 10.0),
    "labelling.ahead_start_m": (0.0, 100.0),
    "labelling.ahead_spacing_m": (0.0, 10.0),
    "labelling.ahead_count": (0, 10_000),
    "labelling.max_press_gap_s": (0.0, 3600.0),
    "joy.button": (0, 255),
    "timing.odometry_tolerance_s": (0.0, 10.0),
    "motion.track_width_m": (0.0, 20.0),
    "camera.translation_m": (-100.0, 100.0),
}
#: Settings whose lower limit is excluded (a size or spacing of 0 means nothing).
_OPEN_BELOW = {"grid.cell_size_m", "labelling.pose_spacing_m", "labelling.ahead_spacing_m",
               "labelling.max_press_gap_s", "timing.odometry_tolerance_s",
               "motion.track_width_m"}


def _check(key: str, value: float, name: str | None = None) -> None:
    low, high = LIMITS[key]
    _between(name or key.partition(".")[2], value, low, high, low_open=key in _OPEN_BELOW)


@dataclass(frozen=True)
class PatchConfig:
    """The cell-height patch (YAML section ``grid``): ``n_cells`` x ``n_cells`` cells of
    ``cell_size_m`` centred on a pose (seed 000: 5 x 5 cells of 0.25 m, a 1.25 m patch).

    The terrain pipeline (:func:`terragp.terrain.build_patch_set`, ``terragp.terrain.PatchConfig``)
    and the configuration file share this one class.

    Attributes
    ----------
    n_cells : int
        Cells per side (the paper: 5).
    cell_size_m : float
        Cell side (the paper: 0.25 m).
    min_points_per_cell : int
        Density threshold: a patch with a cell holding fewer points is dropped (and counted).
    ground_offset_m : float
        Height of the pose frame above the ground when the robot stands on flat ground: cell
        heights are relative to ``pose z - ground_offset_m`` (0 for a ``base_link`` at ground
        level, e.g. about 0.7 m for a lidar frame on a Husky).
    history_frames : int
        Clouds kept in the rolling local map (50 frames of 15 cm cover 7.5 m of travel).
    height_reference : {"support", "pose"}
        What "relative to the robot" is measured from. ``"support"`` (default): the median of
        the patch's border cells, where the wheels of a robot standing there rest; the same rule
        for driven poses, poses added ahead of a press and map poses, and free of odometry height
        drift. ``"pose"``: the pose's own height minus ``ground_offset_m``; poses added ahead of a
        press then keep the press pose's height, so a hill ahead shows as large offsets.

    Raises
    ------
    ConfigError
        (an :class:`~terragp.errors.InputError`) for a value out of range.
    """

    n_cells: int = 5
    cell_size_m: float = 0.25
    min_points_per_cell: int = 3
    ground_offset_m: float = 0.0
    history_frames: int = 50
    height_reference: Literal["support", "pose"] = "support"

    def __post_init__(self) -> None:
        if self.height_reference not in ("support", "pose"):
            raise ConfigError(f"height_reference={self.height_reference!r}; expected 'support' "
                              "or 'pose'")
        for name in ("n_cells", "cell_size_m", "min_points_per_cell", "ground_offset_m",
                     "history_frames"):
            _check(f"grid.{name}", getattr(self, name))

    @property
    def half_m(self) -> float:
        """Half the patch side (m)."""
        return 0.5 * self.n_cells * self.cell_size_m

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class LabelConfig:
    """Labels from a demonstration (YAML section ``labelling``; seed 000, Fig. 5).

    Poses driven over are traversable, one every ``pose_spacing_m`` of travel. At a button
    press, ``ahead_count`` poses are added in front of the robot, the first ``ahead_start_m``
    ahead and then every ``ahead_spacing_m``, and labelled untraversable; a press further than
    ``max_press_gap_s`` from every odometry pose is skipped. The defaults reproduce the paper's
    counts (7726 traversable patches over 258 m; 751 untraversable from 16 presses). The
    labelling (:func:`terragp.terrain.label_demonstration`, ``terragp.terrain.LabelConfig``) and
    the configuration file share this one class.

    Attributes
    ----------
    pose_spacing_m : float
        Travel between driven (traversable) poses. The paper's 7726 traversable patches over
        258 m are one every 3.3 cm.
    ahead_start_m : float
        Distance ahead of the robot of the first untraversable pose of a press.
    ahead_spacing_m : float
        Spacing of the untraversable poses.
    ahead_count : int
        Untraversable poses per press (the paper: 751 from 16 presses, about 47).
    max_press_gap_s : float
        A press further than this from every odometry pose cannot be placed (skipped, counted).

    Raises
    ------
    ConfigError
        (an :class:`~terragp.errors.InputError`) for a value out of range.
    """

    pose_spacing_m: float = 0.033
    ahead_start_m: float = 0.45
    ahead_spacing_m: float = 0.03
    ahead_count: int = 47
    max_press_gap_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("pose_spacing_m", "ahead_start_m", "ahead_spacing_m", "ahead_count",
                     "max_press_gap_s"):
            _check(f"labelling.{name}", getattr(self, name))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class MotionConfig:
    """Motion drives (seed 001). ``command_type``: ``"auto"`` accepts ``geometry_msgs/Twist``
    and ``TwistStamped`` on ``topics.cmd``; naming one refuses the other."""

    track_width_m: float = 0.8
    command_type: Literal["auto", "Twist", "TwistStamped"] = "auto"


@dataclass(frozen=True)
class Config:
    """Everything that turns a bag into terragp logs, grids and labels."""

    topics: TopicsConfig = field(default_factory=TopicsConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    joy: JoyConfig = field(default_factory=JoyConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    grid: PatchConfig = field(default_factory=PatchConfig)
    labelling: LabelConfig = field(default_factory=LabelConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def base_frame(self) -> str:
        """The robot's base frame: ``camera.base_frame`` if given, else ``frames.base``."""
        return self.camera.base_frame or self.frames.base


def default_camera_extrinsic() -> np.ndarray:
    """The default ``T_base_camera`` (4, 4): a mast camera 1.6 m up, looking 30 degrees down."""
    return CameraConfig().extrinsic()


# --------------------------------------------------------------------------- validation

def _validate(cfg: Config) -> None:
    """Checks across a section's fields (``grid`` and ``labelling`` check themselves)."""
    _check("joy.button", cfg.joy.button, "joy.button (a button index)")
    _check("timing.odometry_tolerance_s", cfg.timing.odometry_tolerance_s,
           "timing.odometry_tolerance_s")
    _check("motion.track_width_m", cfg.motion.track_width_m, "motion.track_width_m")
    _validate_camera(cfg.camera)
    for name in ("clouds", "odometry", "imu", "joy", "cmd", "ground_truth", "tf", "tf_static"):
        if getattr(cfg.topics, name) == "":
            raise ConfigError(f"topics.{name} must be a topic name such as '/{name}' or null "
                              "(absent), got empty")
    for name in ("odom", "base"):
        if not getattr(cfg.frames, name):
            raise ConfigError(f"frames.{name} must be a frame id such as 'odom', got empty")
    if cfg.camera.base_frame == "":
        raise ConfigError("camera.base_frame must be a frame id or null (frames.base), got empty")


def _validate_camera(cam: CameraConfig) -> None:
    if cam.matrix is not None:
        m = np.asarray(cam.matrix, dtype=float)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)) or np.abs(m).max() > 100.0:
            raise ConfigError(
                "camera.matrix must be a 4x4 nested list of finite values with translations "
                f"between -100 and 100 m, got shape {m.shape}")
        if not np.allclose(m[3], [0, 0, 0, 1]):
            raise ConfigError("camera.matrix's last row must be [0, 0, 0, 1] (a rigid transform)")
        rot = m[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise ConfigError("camera.matrix's upper-left 3x3 block must be a rotation matrix")
    else:
        for i, v in enumerate(cam.translation_m):
            _check("camera.translation_m", v, f"camera.translation_m[{i}]")
        q = np.asarray(cam.rotation_xyzw, dtype=float)
        if not abs(np.linalg.norm(q) - 1.0) < 1e-3:
            raise ConfigError(
                f"camera.rotation_xyzw must be a unit quaternion (x, y, z, w), got norm "
                f"{np.linalg.norm(q):.4f}"
            )


# --------------------------------------------------------------------------- dict <-> dataclass

def config_from_dict(data: dict[str, Any] | None) -> Config:
    """Build a :class:`Config` from a (possibly partial) nested dict; missing keys take defaults.

    Raises
    ------
    ConfigError
        Unknown key, wrong type or out-of-range value.
    """
    return from_dict(Config, data, "")


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """Nested plain dict (lists, not tuples) of ``cfg``, ready for YAML or JSON."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


def override_config(cfg: Config, overrides: dict[str, Any]) -> Config:
    """A copy of ``cfg`` with dotted keys replaced, e.g. ``{"topics.clouds": "/stereo/points2",
    "joy.button": 3}``; ``None`` values are skipped (a flag that was not given).

    Raises
    ------
    ConfigError
        Unknown key or a value of the wrong type.
    """
    data = config_to_dict(cfg)
    for dotted, value in overrides.items():
        if value is None:
            continue
        section, _, key = dotted.partition(".")
        if section not in data or not key:
            raise ConfigError(f"unknown key {dotted!r}; keys look like 'topics.clouds'")
        data[section][key] = list(value) if isinstance(value, tuple) else value
    return config_from_dict(data)


def load_config(path: str | Path | None = None) -> Config:
    """Load a YAML configuration; ``None`` gives the defaults.

    A partial file is fine: keys not given keep their defaults.

    Raises
    ------
    ConfigError
        Unknown key, wrong type, out-of-range value, or YAML that does not parse.
    FileNotFoundError
        ``path`` does not exist.
    """
    if path is None:
        return Config()
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"config file {p} not found; write one with `terragp config dump > {p.name}`")
    size = p.stat().st_size
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: {size} bytes exceeds the limit of {MAX_CONFIG_BYTES} bytes for "
                          "a configuration file (`terragp config dump` writes about 2000)")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{p}: not UTF-8 text (byte {err.start}); a configuration is YAML "
                          "text") from None
    from terragp._yaml import safe_load_limited

    data = safe_load_limited(text, str(p), ConfigError, MAX_CONFIG_DEPTH,
                             "a configuration needs 3")
    try:
        return config_from_dict(data)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from err


#: The largest configuration file read (the defaults are about 2 kB).
MAX_CONFIG_BYTES = 1_000_000
#: The deepest nesting of mappings and lists read (the configuration needs 3).
MAX_CONFIG_DEPTH = 16


_SECTION_COMMENTS = {
    "topics": "Topic names in your bag (`terragp bag inspect BAG` lists them); null = absent "
    "(odometry: null -> poses from tf; joy: null -> weak labels).",
    "frames": "tf frames: poses are odom -> base (from odometry, or chained through tf).",
    "joy": "Index of the joystick button that marks untraversable terrain (rising edge).",
    "camera": "T_base_camera: cloud frame -> base frame (base_frame null = frames.base). Optical "
    "frames: z forward, x right, y down. source: auto (the bag's tf tree if it chains the base "
    "to the clouds' frame, else these values) | config | tf_static | tf_tree.",
    "timing": "Odometry must lie within odometry_tolerance_s of each cloud stamp.",
    "grid": "Terrain patch: n_cells x n_cells of cell_size_m (seed 000: 5 x 5 of 0.25 m).",
    "labelling": "Untraversable poses added ahead of the robot at each button press.",
    "motion": "Drives: track width for twist -> side commands; "
    "command_type auto|Twist|TwistStamped.",
}


def dump_config(cfg: Config | None = None) -> str:
    """YAML text of ``cfg`` (defaults if ``None``), one commented section per dataclass.

    ``load_config`` of the text gives back an equal :class:`Config`.
    """
    import yaml

    cfg = Config() if cfg is None else cfg
    parts = ["# terragp configuration (load with --config FILE; omitted keys keep defaults)"]
    for name, section in config_to_dict(cfg).items():
        parts.append(f"\n# {_SECTION_COMMENTS.get(name, name)}")
        parts.append(
            yaml.safe_dump({name: section}, sort_keys=False, default_flow_style=False).rstrip()
        )
    return "\n".join(parts) + "\n"


def as_config(config: Config | None) -> Config:
    """``config`` itself, or the defaults for ``None``; a clear error for anything else."""
    if config is None:
        return Config()
    if not isinstance(config, Config):
        raise TypeError(f"config must be a terragp.config.Config (load_config(path)), got "
                        f"{type(config).__name__}")
    return config
