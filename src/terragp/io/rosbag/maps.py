"""Traversability maps as bags: write a map as ``nav_msgs/OccupancyGrid`` and
``grid_map_msgs/GridMap`` (Nav2, RViz and Foxglove open them), and read GridMaps back.

Layouts
-------
Input grids are indexed ``grid[ix, iy]`` with shape ``(nx, ny)``: cell ``(ix, iy)`` has its
centre at ``origin_xy_m + ((ix + 0.5) * resolution_m, (iy + 0.5) * resolution_m)`` in
``frame_id``; NaN is "no data".

* ``nav_msgs/OccupancyGrid``: ``info.width = nx``, ``info.height = ny``, ``info.origin`` the
  lower-left corner of cell (0, 0); row-major from the origin, ``data[iy * nx + ix]``, so cell
  (1, 0) is +x of (0, 0). Values 0-100 are ``round(100 * (1 - p_traversable))`` (the
  probability of being untraversable, as Nav2 reads occupancy), -1 where unknown. One message,
  offered transient-local (latched) as Nav2's static layer expects.
* ``grid_map_msgs/GridMap``: layers from Eigen column-major matrices ``M`` of shape
  ``(rows = nx, cols = ny)`` where ``M(0, 0)`` is the +x,+y corner, rows run along -x and columns
  along -y (``M = grid[::-1, ::-1]``); ``layout.dim[0]`` is ``column_index`` (size ny, stride
  nx * ny), ``dim[1]`` ``row_index`` (size nx, stride nx); ``info.pose`` is the map centre;
  NaN = no data. Layers ``traversability``, ``entropy``, ``elevation`` (those given).

References
----------
``nav_msgs/MapMetaData`` (``resolution``: the cell size in metres); ANYbotics ``grid_map``
(``GridMapRosConverter``: Eigen column-major layers, circular-buffer start indices).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terragp.errors import LogReadError
from terragp.io.rosbag.messages import header_msg, path_msg, pose_msg, stamp_of, time_msg
from terragp.io.rosbag.reader import (
    Handler,
    iterate_messages,
    open_bag,
    resolve_bag_path,
    strip_frame,
    topic_list,
)
from terragp.io.rosbag.topics import GRIDMAP_TOPIC, MAP_TOPIC, PATH_TOPIC
from terragp.io.rosbag.typestore import grid_map_typestore
from terragp.io.rosbag.writer import BagWriter
from terragp.logs import PoseSeries

__all__ = [
    "write_map_bag",
    "occupancy_from_traversability",
    "grid_to_gridmap_layer",
    "read_map_bag",
    "MapGrids",
]


# ---------------------------------------------------------------------------------- write

def occupancy_from_traversability(p_traversable: np.ndarray) -> np.ndarray:
    """Occupancy values 0-100 (``round(100 * (1 - p))``) and -1 where ``p`` is NaN, as int8."""
    p = np.asarray(p_traversable, dtype=float)
    occ = np.full(p.shape, -1, dtype=np.int8)
    ok = np.isfinite(p)
    occ[ok] = np.clip(np.rint(100.0 * (1.0 - np.clip(p[ok], 0.0, 1.0))), 0, 100).astype(np.int8)
    return occ


def grid_to_gridmap_layer(grid: np.ndarray) -> np.ndarray:
    """Flatten ``grid[ix, iy]`` (nx, ny) into GridMap's column-major float32 layer data.

    The Eigen matrix is ``M = grid[::-1, ::-1]`` (``M(0, 0)`` the +x,+y corner, rows along -x,
    columns along -y) stored column by column: ``data[c * nx + r] = M[r, c]``.
    """
    g = np.asarray(grid, dtype=np.float32)
    return np.asarray(g[::-1, ::-1].flatten(order="F"), dtype=np.float32)


def _check_grid(name: str, grid: np.ndarray, shape: tuple[int, ...] | None) -> np.ndarray:
    """``grid`` as a float (nx, ny) array, of the traversability grid's ``shape`` if given."""
    g = np.asarray(grid, dtype=float)
    if g.ndim != 2 or 0 in g.shape:
        raise ValueError(
            f"{name} must be a non-empty 2-D grid indexed [ix, iy], got shape {g.shape}")
    if shape is not None and g.shape != shape:
        raise ValueError(f"{name} has shape {g.shape}, but traversability has {shape}")
    return g


def write_map_bag(path: str | Path, traversability: np.ndarray, *,
                  origin_xy_m: tuple[float, float], resolution_m: float,
                  entropy: np.ndarray | None = None, elevation: np.ndarray | None = None,
                  frame_id: str = "odom", stamp_ns: int = 0, driven_path: PoseSeries | None = None,
                  flavour: str = "mcap", force: bool = False,
                  extra_layers: dict[str, np.ndarray] | None = None) -> Path:
    """Write a traversability map as one ``nav_msgs/OccupancyGrid`` and one
    ``grid_map_msgs/GridMap`` (and, if given, the driven ``nav_msgs/Path``).

    Parameters
    ----------
    path : str or Path
        Bag to create (a folder for ROS 2 flavours; ends in ``.bag`` for ``"ros1"``).
    traversability : ndarray of shape (nx, ny)
        Probability of being traversable per cell, indexed ``[ix, iy]`` (see the module
        docstring for the layouts written); NaN = unknown.
    origin_xy_m : (float, float)
        Lower-left corner (min x, min y) of cell (0, 0) in ``frame_id``.
    resolution_m : float
        Cell size in metres (``nav_msgs/MapMetaData.resolution``), > 0.
    entropy, elevation : ndarray of shape (nx, ny), optional
        Normalised entropy in [0, 1] and elevation in metres; extra GridMap layers.
    frame_id : str
        Frame of the map (``odom``: labels and maps are accumulated in ``odom``).
    stamp_ns : int
        Stamp of the map messages.
    driven_path : PoseSeries, optional
        Written as a ``nav_msgs/Path`` on :data:`PATH_TOPIC`.
    extra_layers : dict of str to ndarray of shape (nx, ny), optional
        More GridMap layers, in order, after ``entropy`` and ``elevation`` (e.g. the
        per-heading probabilities of :func:`terragp.terrain.map_demonstration`).

    Topics: :data:`MAP_TOPIC` (OccupancyGrid, latched), :data:`GRIDMAP_TOPIC` (GridMap, latched).

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``force`` is false.
    ValueError
        Grids of different shapes, non-positive cell size, unknown flavour.
    """
    trav = _check_grid("traversability", traversability, None)
    ent = None if entropy is None else _check_grid("entropy", entropy, trav.shape)
    elev = None if elevation is None else _check_grid("elevation", elevation, trav.shape)
    if not resolution_m > 0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    nx, ny = trav.shape
    ox, oy = float(origin_xy_m[0]), float(origin_xy_m[1])
    w = BagWriter(path, flavour, force, grid_map_typestore(flavour))
    ts = w.ts
    t = ts.types
    identity = np.array([0.0, 0.0, 0.0, 1.0])

    occ = occupancy_from_traversability(trav)
    info = t["nav_msgs/msg/MapMetaData"](
        map_load_time=time_msg(ts, stamp_ns), resolution=float(resolution_m), width=nx,
        height=ny, origin=pose_msg(ts, np.array([ox, oy, 0.0]), identity))
    w.topic(MAP_TOPIC, "nav_msgs/msg/OccupancyGrid", latched=True)
    w.add(MAP_TOPIC, stamp_ns, t["nav_msgs/msg/OccupancyGrid"](
        header=header_msg(ts, stamp_ns, frame_id), info=info,
        data=np.ascontiguousarray(occ.T).reshape(-1)))  # data[iy * nx + ix]

    extra = [("entropy", ent), ("elevation", elev)]
    for name, grid in (extra_layers or {}).items():
        if name in ("traversability", "entropy", "elevation"):
            raise ValueError(f"extra layer {name!r} would replace a built-in GridMap layer")
        extra.append((str(name), _check_grid(str(name), grid, trav.shape)))
    layers = [("traversability", trav)] + [(n, g) for n, g in extra if g is not None]
    dim = t["std_msgs/msg/MultiArrayDimension"]
    arrays = [t["std_msgs/msg/Float32MultiArray"](
        layout=t["std_msgs/msg/MultiArrayLayout"](
            dim=[dim(label="column_index", size=ny, stride=nx * ny),
                 dim(label="row_index", size=nx, stride=nx)], data_offset=0),
        data=grid_to_gridmap_layer(g)) for _, g in layers]
    centre = np.array([ox + 0.5 * nx * resolution_m, oy + 0.5 * ny * resolution_m, 0.0])
    info_kw = {"resolution": float(resolution_m), "length_x": float(nx * resolution_m),
               "length_y": float(ny * resolution_m), "pose": pose_msg(ts, centre, identity)}
    body = {"layers": [n for n, _ in layers], "basic_layers": ["traversability"], "data": arrays,
            "outer_start_index": 0, "inner_start_index": 0}
    if flavour == "ros1":
        gm = t["grid_map_msgs/msg/GridMap"](
            info=t["grid_map_msgs/msg/GridMapInfo"](header=header_msg(ts, stamp_ns, frame_id),
                                                    **info_kw), **body)
    else:
        gm = t["grid_map_msgs/msg/GridMap"](header=header_msg(ts, stamp_ns, frame_id),
                                            info=t["grid_map_msgs/msg/GridMapInfo"](**info_kw),
                                            **body)
    w.topic(GRIDMAP_TOPIC, "grid_map_msgs/msg/GridMap", latched=True)
    w.add(GRIDMAP_TOPIC, stamp_ns, gm)
    if driven_path is not None and len(driven_path.stamp_ns):
        w.topic(PATH_TOPIC, "nav_msgs/msg/Path", latched=True)
        w.add(PATH_TOPIC, stamp_ns, path_msg(ts, driven_path, stamp_ns))
    w.custom["terragp.kind"] = "traversability_map"
    return w.close()


# ----------------------------------------------------------------------------------- read

@dataclass(frozen=True)
class MapGrids:
    """Grids read back from a map bag, indexed ``[ix, iy]`` as :func:`write_map_bag` takes them:
    cell ``(ix, iy)`` has its centre at ``origin_xy_m + (ix + 0.5, iy + 0.5) * resolution_m``
    (``resolution_m``: the cell size, ``MapMetaData.resolution``). ``layers`` maps layer names
    (``traversability``, ``entropy``, ``elevation``, ...) to (nx, ny) float arrays with NaN = no
    data; ``occupancy`` is the OccupancyGrid's int8 values (-1 unknown) if the bag has one."""

    layers: dict[str, np.ndarray]
    origin_xy_m: tuple[float, float]
    resolution_m: float
    frame_id: str
    stamp_ns: int
    occupancy: np.ndarray | None = None


def _gridmap_layer(arr: Any, outer: int, inner: int, where: str) -> np.ndarray:
    dims = list(arr.layout.dim)
    data = np.asarray(arr.data, dtype=np.float64)
    if len(dims) != 2:
        raise LogReadError(f"{where}: a GridMap layer needs 2 layout dimensions, got {len(dims)}")
    if dims[0].label == "column_index":  # Eigen column-major (grid_map's default)
        cols, rows = int(dims[0].size), int(dims[1].size)
        if data.size != rows * cols:
            raise LogReadError(f"{where}: layer holds {data.size} values for {rows} x {cols}")
        m = data.reshape(cols, rows).T
    elif dims[0].label == "row_index":
        rows, cols = int(dims[0].size), int(dims[1].size)
        if data.size != rows * cols:
            raise LogReadError(f"{where}: layer holds {data.size} values for {rows} x {cols}")
        m = data.reshape(rows, cols)
    else:
        raise LogReadError(f"{where}: unknown GridMap layout label {dims[0].label!r}; expected "
                           f"'column_index' or 'row_index'")
    m = np.roll(m, (-outer, -inner), axis=(0, 1))  # undo grid_map's circular buffer
    return m[::-1, ::-1].copy()  # M(0, 0) is the +x,+y corner -> grid[ix, iy]


def read_map_bag(bag: str | Path, topic: str | None = None) -> MapGrids:
    """Read the last ``grid_map_msgs/GridMap`` (on ``topic``, or the first GridMap topic) of a
    bag into :class:`MapGrids`, plus the OccupancyGrid of the same bag if there is one.

    Reads the maps written by :func:`~terragp.io.write_map_bag` and GridMaps of other tools
    (ROS 1 and ROS 2 layouts, column- or row-major layers, circular-buffer start indices). Map
    orientation is assumed axis-aligned, as grid_map does.

    Raises
    ------
    LogReadError
        No GridMap in the bag, or a layer whose layout does not match its size.
    """
    path = resolve_bag_path(bag)
    with open_bag(path) as reader:
        gm_conns = [c for c in reader.connections if c.msgtype == "grid_map_msgs/msg/GridMap"
                    and (topic is None or c.topic == topic)]
        if not gm_conns:
            raise LogReadError(
                f"{path}: no grid_map_msgs/GridMap{f' on {topic}' if topic else ''}; "
                f"topics in this bag: {topic_list(reader)}")
        gm_topic = gm_conns[0].topic
        occ_conns = [c for c in reader.connections if c.msgtype == "nav_msgs/msg/OccupancyGrid"]
        found: dict[str, Any] = {}

        def keep(name: str) -> Handler:
            return lambda msg, t: found.__setitem__(name, (msg, t))

        handlers = {gm_topic: keep("gridmap")}
        if occ_conns:
            handlers[occ_conns[0].topic] = keep("occupancy")
        conns = [c for c in gm_conns if c.topic == gm_topic] + [
            c for c in occ_conns if c.topic == occ_conns[0].topic]
        iterate_messages(reader, path, handlers, conns)
    if "gridmap" not in found:
        raise LogReadError(f"{path}: topic {gm_topic} holds no GridMap messages")
    gm, t_ns = found["gridmap"]
    info = gm.info
    header = getattr(gm, "header", None) or getattr(info, "header", None)
    outer, inner = int(gm.outer_start_index), int(gm.inner_start_index)
    if len(gm.layers) != len(gm.data):
        raise LogReadError(f"{path}: the GridMap on {gm_topic} names {len(gm.layers)} layers but "
                           f"holds data for {len(gm.data)}")
    layers = {str(name): _gridmap_layer(arr, outer, inner, f"{path} layer {name!r}")
              for name, arr in zip(gm.layers, gm.data, strict=True)}
    res = float(info.resolution)
    centre = info.pose.position
    origin = (float(centre.x) - 0.5 * float(info.length_x),
              float(centre.y) - 0.5 * float(info.length_y))
    occupancy = None
    if "occupancy" in found:
        og = found["occupancy"][0]
        w, h = int(og.info.width), int(og.info.height)
        occupancy = np.asarray(og.data, dtype=np.int8).reshape(h, w).T.copy()  # [ix, iy]
    return MapGrids(layers=layers, origin_xy_m=origin, resolution_m=res,
                    frame_id=strip_frame(header.frame_id) if header is not None else "",
                    stamp_ns=stamp_of(header.stamp) if header is not None else t_ns,
                    occupancy=occupancy)
