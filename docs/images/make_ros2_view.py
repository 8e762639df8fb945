"""Draw ``docs/images/ros2_view.png`` from what ``terragp node traversability`` publishes.

Plays a small simulated demonstration bag (``terragp bag play``'s :func:`play_bag`) into the
node (a subprocess, loopback only, a random domain), captures ``/terragp/traversability``,
``/terragp/traversability_cloud``, ``/terragp/help_request`` and ``/terragp/status`` with a
subscriber, and renders them as RViz or Foxglove shows them: the OccupancyGrid as a costmap
with the help requests as arrows, and the cloud coloured by p(untraversable).

Usage (from the repository root, with the ``ros2`` extra)::

    python docs/images/make_ros2_view.py [--out docs/images/ros2_view.png]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import random
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "docs" / "images" / "ros2_view.png"))
    a = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 101)))
    spec = importlib.util.spec_from_file_location("_h", ROOT / "tests" / "ros2" / "_helpers.py")
    h = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(h)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from terragp.ros2._convert import cloud_fields
    from terragp.ros2.bag_play import play_bag
    from terragp.sim.arena import ArenaConfig
    from terragp.sim.arena_bag import simulate_demonstration_bag
    from terragp.sim.arena_drive import DemonstrationConfig
    from terragp.terrain.from_bag import train_traversability_from_bag

    d = Path(tempfile.mkdtemp(prefix="terragp_ros2_view_"))
    sim = simulate_demonstration_bag(
        d / "demo", random_state=1,
        demonstration=DemonstrationConfig(path_length_m=12.0, n_presses=2, frame_spacing_m=0.4),
        arena_config=ArenaConfig(size_m=20.0, n_hills=4))
    train_traversability_from_bag(d / "demo", d / "model.npz",
                                  params={"theta1": 0.5, "theta2": 0.3, "theta3": 3.0,
                                          "theta4": 0.3})
    proc = h.start_node(["--model", str(d / "model.npz")], {"qos.sensor": "reliable"})
    L = h.Listener()
    try:
        play_bag(d / "demo", rate=10.0, wait_for=["/camera/points", "/odom"], wait_timeout_s=30)
        L.wait(lambda s: s.status and s.status[-1]["n_clouds"] >= sim["n_clouds"]
               and s.status[-1]["pending_clouds"] == 0, 120)
    finally:
        h.stop_node(proc)
    m, cloud, helps, status = L.maps[-1], L.clouds[-1], list(L.help), L.status[-1]
    L.close()

    occ = np.frombuffer(bytes(m.data), dtype=np.int8).reshape(m.info.height, m.info.width)
    r, ox, oy = m.info.resolution, m.info.origin.position.x, m.info.origin.position.y
    ext = (ox, ox + m.info.width * r, oy, oy + m.info.height * r)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.4), facecolor="#303030")
    img = np.where(occ < 0, np.nan, occ.astype(float))
    cmap = matplotlib.colormaps["RdYlGn_r"].copy()
    cmap.set_bad("#6b6b6b")
    ax[0].imshow(img, origin="lower", extent=ext, cmap=cmap, vmin=0, vmax=100,
                 interpolation="nearest")
    for p in helps:
        x, y = p.pose.position.x, p.pose.position.y
        yaw = 2.0 * np.arctan2(p.pose.orientation.z, p.pose.orientation.w)
        ax[0].arrow(x, y, 0.8 * np.cos(yaw), 0.8 * np.sin(yaw), width=0.12, color="#d040ff")
    ax[0].set_title(f"/terragp/traversability (OccupancyGrid {m.info.width} x "
                    f"{m.info.height}, {r} m)\n+ /terragp/help_request ({len(helps)}, magenta)",
                    color="w", fontsize=9)
    f = cloud_fields(cloud)
    sc = ax[1].scatter(f["x"], f["y"], c=f["p_untraversable"], s=4 + 30 * f["entropy"],
                       cmap="RdYlGn_r", vmin=0, vmax=1, marker="s", linewidths=0)
    ax[1].set_title(f"/terragp/traversability_cloud ({f['x'].size} points)\ncolour "
                    "p_untraversable, size entropy", color="w", fontsize=9)
    cb = fig.colorbar(sc, ax=ax[1], fraction=0.046)
    cb.ax.tick_params(colors="w")
    for a_ in ax:
        a_.set_facecolor("#303030")
        a_.set_aspect("equal")
        a_.set_xlim(ext[0], ext[1])
        a_.set_ylim(ext[2], ext[3])
        a_.tick_params(colors="w", labelsize=7)
        a_.grid(color="#505050", lw=0.5)
    fig.suptitle(f"frame odom; /terragp/status: n_train {status['n_train']}, "
                 f"{status['n_clouds']} clouds, coverage {status['coverage']:.2f}",
                 color="w", fontsize=9)
    fig.tight_layout()
    fig.savefig(a.out, dpi=80, facecolor=fig.get_facecolor())
    print(f"wrote {a.out}")


if __name__ == "__main__":
    sys.exit(main())
