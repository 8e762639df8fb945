"""The tf tree of a bag: static and dynamic transforms, chained and interpolated.

``/tf`` and ``/tf_static`` carry ``tf2_msgs/TFMessage`` (ROS 2, and ROS 1 bags recorded with
tf2) or ``tf/tfMessage`` (ROS 1's older type; the same layout): lists of
``geometry_msgs/TransformStamped``, each ``T_parent_child`` (a point in the child frame, mapped
into the parent frame) at ``header.stamp``. :class:`TfBuffer` collects both topics and answers
``T_a_b`` at any stamps through a chain of frames (either edge direction, intermediate frames
allowed), as tf2's ``lookupTransform`` does: each dynamic edge is interpolated at the stamps
(positions linearly, rotations by spherical linear interpolation,
:class:`scipy.spatial.transform.Slerp`) and the edges are composed. A stamp outside an edge's
recorded span by more than ``tolerance_ns`` has no transform (tf2 refuses to extrapolate); within
it, the nearest end's transform holds.
"""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terragp.config import Config
from terragp.errors import LogReadError
from terragp.io.rosbag.reader import message_stamp, strip_frame
from terragp.logs import PoseSeries

__all__ = ["TfBuffer", "TfChain", "tf_poses"]


@dataclass(frozen=True)
class TfChain:
    """A chain of tf edges from ``frames[0]`` to ``frames[-1]``.

    ``edges[i]`` joins ``frames[i]`` to ``frames[i + 1]``: ``(parent, child)`` as recorded and
    whether it is traversed child -> parent (``inverted``); ``static[i]`` says whether it came
    from the static topic.
    """

    frames: tuple[str, ...]
    edges: tuple[tuple[str, str], ...]
    inverted: tuple[bool, ...]
    static: tuple[bool, ...]

    @property
    def is_static(self) -> bool:
        """True when every edge is static (one transform for all stamps)."""
        return all(self.static)

    def describe(self) -> str:
        """``odom -> base_footprint -> base_link`` (the frames, in order)."""
        return " -> ".join(self.frames)


def _matrix(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N, 4, 4) transforms from translations (N, 3) and quaternions (N, 4) ``x, y, z, w``."""
    from scipy.spatial.transform import Rotation

    m = np.tile(np.eye(4), (t.shape[0], 1, 1))
    m[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    m[:, :3, 3] = t
    return m


def _inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (N, 4, 4): ``[R^T, -R^T t]``."""
    out = np.tile(np.eye(4), (m.shape[0], 1, 1))
    rt = np.transpose(m[:, :3, :3], (0, 2, 1))
    out[:, :3, :3] = rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", rt, m[:, :3, 3])
    return out


class TfBuffer:
    """Transforms of a bag's ``topics.tf`` (dynamic) and ``topics.tf_static`` (static).

    Use :meth:`dynamic` and :meth:`static` as the topics' message handlers, then :meth:`chain`
    and :meth:`lookup`. Frame ids lose ROS 1's leading ``/``. A static edge recorded twice keeps
    its last value; a dynamic edge keeps every sample (repeated stamps: the last).
    """

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.static_edges: dict[tuple[str, str], np.ndarray] = {}
        self._samples: dict[tuple[str, str], list[tuple[int, tuple[float, ...]]]] = \
            defaultdict(list)
        self._series: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    # ----------------------------------------------------------------------- collecting
    @staticmethod
    def _unpack(tr: Any) -> tuple[str, str, tuple[float, ...]]:
        t, q = tr.transform.translation, tr.transform.rotation
        return (strip_frame(tr.header.frame_id), strip_frame(tr.child_frame_id),
                (t.x, t.y, t.z, q.x, q.y, q.z, q.w))

    def static(self, msg: Any, t_ns: int) -> None:
        """Handler of the static topic."""
        for tr in msg.transforms:
            parent, child, v = self._unpack(tr)
            a = np.asarray(v, dtype=float)
            if np.all(np.isfinite(a)) and np.linalg.norm(a[3:]) > 1e-6:
                self.static_edges[(parent, child)] = _matrix(
                    a[None, :3], a[None, 3:] / np.linalg.norm(a[3:]))[0]

    def dynamic(self, msg: Any, t_ns: int) -> None:
        """Handler of the dynamic topic."""
        for tr in msg.transforms:
            parent, child, v = self._unpack(tr)
            a = np.asarray(v, dtype=float)
            if np.all(np.isfinite(a)) and np.linalg.norm(a[3:]) > 1e-6:
                self._samples[(parent, child)].append(
                    (message_stamp(tr.header, t_ns, self.cfg), v))
        self._series.clear()

    # ----------------------------------------------------------------------- the tree
    @property
    def dynamic_edges(self) -> list[tuple[str, str]]:
        """``(parent, child)`` of every dynamic edge."""
        return sorted(self._samples)

    def describe_edges(self) -> str:
        """``a->b (static), c->d (n samples), ...`` for reports and errors ("none" if empty)."""
        parts = [f"{a}->{b} (static)" for a, b in sorted(self.static_edges)]
        parts += [f"{a}->{b} ({len(s)} samples)" for (a, b), s in sorted(self._samples.items())]
        return ", ".join(parts) or "none"

    def __len__(self) -> int:
        return len(self.static_edges) + len(self._samples)

    def chain(self, parent: str, child: str, static_only: bool = False) -> TfChain | None:
        """The shortest chain of edges from ``parent`` to ``child`` (``None`` if none)."""
        graph: dict[str, list[tuple[str, tuple[str, str], bool, bool]]] = defaultdict(list)
        edges = [(e, True) for e in self.static_edges]
        if not static_only:
            edges += [(e, False) for e in self._samples if e not in self.static_edges]
        for (a, b), is_static in edges:
            graph[a].append((b, (a, b), False, is_static))
            graph[b].append((a, (a, b), True, is_static))
        prev: dict[str, tuple[str, tuple[str, str], bool, bool] | None] = {parent: None}
        todo = deque([parent])
        while todo:
            f = todo.popleft()
            if f == child:
                break
            for nxt, edge, inv, st in graph[f]:
                if nxt not in prev:
                    prev[nxt] = (f, edge, inv, st)
                    todo.append(nxt)
        if child not in prev:
            return None
        frames, edges_, inverted, static = [child], [], [], []
        node = child
        while (step := prev[node]) is not None:
            node, edge, inv, st = step
            frames.append(node)
            edges_.append(edge)
            inverted.append(inv)
            static.append(st)
        return TfChain(tuple(reversed(frames)), tuple(reversed(edges_)),
                       tuple(reversed(inverted)), tuple(reversed(static)))

    def stamps(self, chain: TfChain) -> np.ndarray:
        """Sorted stamps (ns) of the dynamic edges of ``chain``."""
        parts = [self._edge_series(e)[0] for e, st in zip(chain.edges, chain.static,
                                                           strict=True) if not st]
        return np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)

    def _edge_series(self, edge: tuple[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if edge not in self._series:
            samples = sorted(self._samples[edge], key=lambda s: s[0])
            st = np.asarray([s[0] for s in samples], dtype=np.int64)
            v = np.asarray([s[1] for s in samples], dtype=float)
            last = np.concatenate([np.diff(st) > 0, [True]])  # repeated stamp: keep the last
            st, v = st[last], v[last]
            q = v[:, 3:] / np.linalg.norm(v[:, 3:], axis=1, keepdims=True)
            self._series[edge] = (st, v[:, :3], q)
        return self._series[edge]

    def _edge_at(self, edge: tuple[str, str], stamps: np.ndarray,
                 tolerance_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """``T_parent_child`` (N, 4, 4) of a dynamic edge at ``stamps`` and which are valid."""
        from scipy.spatial.transform import Rotation, Slerp

        st, pos, quat = self._edge_series(edge)
        valid = (stamps >= st[0] - tolerance_ns) & (stamps <= st[-1] + tolerance_ns)
        clamped = np.clip(stamps, st[0], st[-1])
        if st.size == 1:
            return _matrix(np.repeat(pos, stamps.size, 0), np.repeat(quat, stamps.size, 0)), valid
        # seconds from the first sample: float64 keeps ns precision over days, not over epochs
        ts = (st - st[0]) / 1e9
        tq = (clamped - st[0]) / 1e9
        p = np.stack([np.interp(tq, ts, pos[:, k]) for k in range(3)], axis=1)
        q = Slerp(ts, Rotation.from_quat(quat))(tq).as_quat()
        return _matrix(p, q), valid

    def lookup(self, chain: TfChain, stamps: np.ndarray,
               tolerance_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """``T_first_last`` of ``chain`` at ``stamps`` (N, 4, 4) and a validity mask (N,): a
        stamp is valid when every dynamic edge has samples within ``tolerance_ns`` of it."""
        stamps = np.asarray(stamps, dtype=np.int64)
        T = np.tile(np.eye(4), (stamps.size, 1, 1))
        valid = np.ones(stamps.size, dtype=bool)
        for edge, inv, st in zip(chain.edges, chain.inverted, chain.static, strict=True):
            if st:
                m = np.broadcast_to(self.static_edges[edge], (stamps.size, 4, 4))
            else:
                m, ok = self._edge_at(edge, stamps, tolerance_ns)
                valid &= ok
            T = T @ (_inverse(np.asarray(m)) if inv else m)
        return T, valid


def tf_poses(tf: TfBuffer, path: Path, cfg: Config,
             at_ns: np.ndarray | None = None) -> tuple[PoseSeries, str]:
    """``T_odom_base`` (``frames.odom`` -> ``frames.base``) from the tf tree, at the chain's own
    samples and at ``at_ns`` (the cloud stamps), within ``timing.odometry_tolerance_s`` of the
    recorded transforms; and a description of the source for ``meta["pose_source"]``.

    Raises
    ------
    LogReadError
        No chain between the two frames (the message lists the tree), or no stamp within the
        tolerance of it.
    """
    from scipy.spatial.transform import Rotation

    odom, base = cfg.frames.odom, cfg.frames.base
    chain = tf.chain(odom, base)
    if chain is None:
        raise LogReadError(
            f"{path}: topics.odometry is null, so the poses come from the tf tree, but it has "
            f"no chain from frames.odom {odom!r} to frames.base {base!r} (transforms in this "
            f"bag: {tf.describe_edges()}); set frames.odom and frames.base to frames of this "
            f"tree, or topics.odometry to a nav_msgs/Odometry topic")
    at = np.zeros(0, dtype=np.int64) if at_ns is None else np.asarray(at_ns, dtype=np.int64)
    stamps = np.unique(np.concatenate([at, tf.stamps(chain)]))
    T, valid = tf.lookup(chain, stamps, round(cfg.timing.odometry_tolerance_s * 1e9))
    if not valid.any():
        span = (f"clouds {at[0] / 1e9:.3f}-{at[-1] / 1e9:.3f} s" if at.size
                else "no stamps")
        raise LogReadError(
            f"{path}: no stamp lies within timing.odometry_tolerance_s = "
            f"{cfg.timing.odometry_tolerance_s} s of the tf chain {chain.describe()} ({span}); "
            f"check that the sensors and tf share a clock, or set timing.use_header_stamps: "
            f"false")
    T, stamps = T[valid], stamps[valid]
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    poses = PoseSeries(stamp_ns=stamps, position=T[:, :3, 3].copy(), orientation=q,
                       frame_id=odom, child_frame_id=base)
    kind = ("static" if chain.is_static else
            "interpolated at the cloud stamps" if at.size else "its own samples")
    return poses, f"tf {chain.describe()} ({kind})"
