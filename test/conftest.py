"""Shared fixtures. Every process that starts ROS here runs on loopback, on a ROS domain of its own."""

from __future__ import annotations

import atexit
import itertools
import os
import shutil
import tempfile
from pathlib import Path

import pytest

# The network rule: DDS never leaves this machine, and each test process gets its own domain id.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
_DOMAIN_BASE = 1 + (os.getpid() % 10) * 10
os.environ["ROS_DOMAIN_ID"] = str(_DOMAIN_BASE)
_domains = itertools.count()
# Nodes started by the tests keep their persistent result cache in this run's own ROS_HOME, not the user's.
os.environ["ROS_HOME"] = tempfile.mkdtemp(prefix="gra_ros_test_ros_home_")
atexit.register(shutil.rmtree, os.environ["ROS_HOME"], ignore_errors=True)

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "install"
SHARED_MESHES = REPO.parent / "shared" / "meshes"
CONFIG = REPO / "config"
END_EFFECTORS = [CONFIG / "end_effectors" / "parallel_gripper.yaml", CONFIG / "end_effectors" / "reflex_hand.yaml"]


def next_domain_id() -> int:
    """A fresh domain id (within 1..100) for one node test, distinct from other tests of this process."""
    return _DOMAIN_BASE + 1 + next(_domains) % 9


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> int:
    """Put this test (and the processes it starts) on a ROS domain of its own, loopback only."""
    domain = next_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return domain


def shared_mesh(name: str) -> Path:
    """A real mesh: the package's own copy in data/meshes (always there, so CI runs these tests), else the one in
    ../shared/meshes, else a clean skip."""
    for path in (REPO / "data" / "meshes" / name, SHARED_MESHES / name):
        if path.is_file():
            return path
    pytest.skip(f"real mesh {name} not available (neither data/meshes nor ../shared/meshes has it)")


@pytest.fixture(scope="session")
def end_effectors():
    from gra_ros.core.mcg import load_end_effectors

    return load_end_effectors(END_EFFECTORS)
