"""A simulated demonstration written as a robot would record it: a log file or a ROS bag.

``terragp traversability simulate --out LOG.npz`` (:func:`simulate_demonstration_file`) and
``simulate --bag OUT`` (:func:`simulate_demonstration_bag`): one call of
:func:`terragp.sim.simulate_demonstration` each, written by
:func:`terragp.terrain.save_demonstration` or :func:`terragp.io.write_demonstration_log` (ROS 1,
ROS 2 sqlite3 or MCAP). The bag is what ``train --bag`` and ``map --bag`` read.

Bags are stamped as a robot's clock would stamp them: the simulated times (from 0) plus
:data:`SIM_EPOCH_NS` (2024-01-01 00:00:00 UTC), never 1970 (a stamp of 0 means "the latest
transform" to tf2). Everything else about the drive is unchanged; the ``.npz`` log keeps its
times from 0.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import TypeVar

import numpy as np

from terragp._outdir import check_output_file
from terragp.config import Config, as_config
from terragp.logs import DemonstrationLog, DriveLog, PointCloudFrame
from terragp.sim.arena import ArenaConfig
from terragp.sim.arena_drive import DemonstrationConfig, simulate_demonstration

__all__ = ["SIM_EPOCH_NS", "at_epoch", "simulate_demonstration_bag",
           "simulate_demonstration_file"]

#: The clock a simulated bag starts at: 2024-01-01 00:00:00 UTC in ns since the Unix epoch.
SIM_EPOCH_NS = 1_704_067_200 * 10**9

_Log = TypeVar("_Log", DemonstrationLog, DriveLog)


def _shift(series, offset: int):
    """A copy of a stamped series (``stamp_ns``) ``offset`` ns later (``None`` stays)."""
    if series is None:
        return None
    return dataclasses.replace(series, stamp_ns=np.asarray(series.stamp_ns, np.int64) + offset)


def at_epoch(log: _Log, offset_ns: int = SIM_EPOCH_NS) -> _Log:
    """``log`` with every stamp ``offset_ns`` later (default :data:`SIM_EPOCH_NS`): a
    simulated log (times from 0) as a robot's clock would stamp it; nothing else changes."""
    off = int(offset_ns)
    if isinstance(log, DriveLog):
        return dataclasses.replace(log, commands=_shift(log.commands, off),
                                   imu=_shift(log.imu, off), pose=_shift(log.pose, off))
    clouds = [PointCloudFrame(stamp_ns=int(c.stamp_ns) + off, points=c.points,
                              frame_id=c.frame_id) for c in log.clouds]
    return dataclasses.replace(
        log, clouds=clouds, odometry=_shift(log.odometry, off), imu=_shift(log.imu, off),
        ground_truth=_shift(log.ground_truth, off),
        button_stamps_ns=np.asarray(log.button_stamps_ns, np.int64) + off)


def simulate_demonstration_file(out_path: str | Path, quick: bool = False, random_state: int = 0,
                                force: bool = False) -> dict:
    """Simulate a demonstration and write its log (``.npz``).

    Parameters
    ----------
    out_path : str or Path
        Log file to write (:func:`terragp.terrain.load_demonstration` reads it).
    quick : bool
        The 20 m arena with a 45 m drive and 4 presses instead of the paper-sized one.
    random_state : int
        Seeds the world, the operator and the sensors (``--seed``).
    force : bool
        Replace an existing file (checked before simulating).

    Returns
    -------
    dict
        The log's scalar ``meta`` (path length, duration, frames, presses, ...) and ``path``.
    """
    from terragp.terrain.logfile import save_demonstration

    check_output_file(out_path, force)
    log = simulate_demonstration(random_state=random_state, quick=quick)
    save_demonstration(log, out_path, force=True)
    return {k: v for k, v in log.meta.items() if not isinstance(v, dict)} | {"path": str(out_path)}


def simulate_demonstration_bag(out_bag: str | Path, quick: bool = True, random_state: int = 0,
                               flavour: str = "mcap", force: bool = False,
                               config: Config | None = None,
                               demonstration: DemonstrationConfig | None = None,
                               arena_config: ArenaConfig | None = None) -> dict:
    """Simulate a demonstration (:func:`terragp.sim.simulate_demonstration`) and write it as a
    bag with :func:`terragp.io.write_demonstration_log`.

    Parameters
    ----------
    out_bag : str or Path
        Bag to create: a folder for ``"mcap"`` / ``"sqlite3"``, a ``.bag`` file for ``"ros1"``.
    quick : bool
        The 20 m arena with a 45 m drive and 4 presses (a few seconds) instead of the paper-sized
        40 m arena, 258 m and 16 presses.
    random_state : int
        Seeds the world, the operator and the sensors (``--seed``).
    flavour : {"mcap", "sqlite3", "ros1"}
    force : bool
        Replace an existing bag.
    config : Config, optional
        Topic names and the joystick button written (the defaults of ``terragp config dump``).
    demonstration : DemonstrationConfig, optional
        Drive settings (overrides ``quick``'s).
    arena_config : ArenaConfig, optional
        World settings (overrides ``quick``'s).

    Returns
    -------
    dict
        ``bag``, ``flavour``, ``n_clouds``, ``n_presses``, ``path_length_m``, ``duration_s``,
        ``start_ns`` (:data:`SIM_EPOCH_NS` plus the first simulated stamp), ``simulate_s``,
        ``write_s``.

    Raises
    ------
    OutputExistsError
        ``out_bag`` exists and ``force`` is false (checked before simulating).
    """
    from terragp.io import check_flavour, check_target, write_demonstration_log

    cfg = as_config(config)
    path = Path(out_bag)
    check_flavour(path, flavour)
    check_target(path, force)
    t0 = time.perf_counter()
    log = simulate_demonstration(random_state=int(random_state), quick=quick,
                                 config=demonstration, arena_config=arena_config)
    t1 = time.perf_counter()
    written = write_demonstration_log(at_epoch(log), path, flavour=flavour, config=cfg,
                                      force=force)
    t2 = time.perf_counter()
    return {"bag": str(written), "flavour": flavour, "n_clouds": len(log.clouds),
            "n_presses": int(np.asarray(log.button_stamps_ns).size),
            "path_length_m": float(log.meta.get("path_length_m", float("nan"))),
            "duration_s": float(log.meta.get("duration_s", float("nan"))),
            "start_ns": SIM_EPOCH_NS + int(log.odometry.stamp_ns[0]),
            "simulate_s": t1 - t0, "write_s": t2 - t1}
