"""What a user without the ``ros2`` extra sees (runs whether or not rclpy is installed): rclpy
is hidden from a subprocess, which must still import terragp and show the CLI's help, and
whose ``node`` and ``bag play`` commands fail with one line naming the extra."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"

# a meta-path finder that refuses rclpy, as in an install without the wheels
_HIDE = """
import sys
class _NoRclpy:
    def find_spec(self, name, path=None, target=None):
        if name == "rclpy" or name.startswith("rclpy."):
            raise ImportError("No module named 'rclpy'", name="rclpy")
        return None
sys.meta_path.insert(0, _NoRclpy())
from terragp.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _run(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SRC), TERRAGP_NO_PROGRESS="1")
    return subprocess.run([sys.executable, "-c", _HIDE, *args], capture_output=True, text=True,
                          env=env, timeout=120)


def test_help_works_without_rclpy():
    for args in (["--help"], ["node", "traversability", "--help"], ["bag", "play", "--help"]):
        r = _run(*args)
        assert r.returncode == 0, r.stderr
        assert "usage" in r.stdout


def test_node_without_rclpy_names_the_extra(tmp_path):
    r = _run("node", "traversability", "--learn")
    assert r.returncode == 2
    assert 'pip install "terragp[ros2]"' in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_node_needs_a_model_or_learning():
    r = _run("node", "traversability")
    assert r.returncode == 2 and "--model MODEL, --learn" in r.stderr


def test_save_model_needs_learning(tmp_path):
    r = _run("node", "traversability", "--model", str(tmp_path / "m.npz"), "--save-model",
             str(tmp_path / "out.npz"))
    assert r.returncode == 2 and "give --learn too" in r.stderr
