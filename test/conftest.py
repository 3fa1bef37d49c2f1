"""Shared fixtures. Every process that starts ROS here runs on loopback, on a ROS domain of its own."""

from __future__ import annotations

import atexit
import itertools
import os
import shutil
import tempfile
from pathlib import Path

import pytest


def _domain_base() -> int:
    """1 + 10 * slot: each test process takes ten domain ids of its own. Under pytest-xdist (``scripts/test`` runs
    two workers) the slot is taken from the worker's index first, so two workers of one run never share one."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    index = int(worker[2:]) if worker.startswith("gw") else 0
    return 1 + ((index + count * (os.getpid() % max(1, 10 // count))) % 10) * 10


# The network rule: DDS never leaves this machine, and each test process gets its own domain id.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
_DOMAIN_BASE = _domain_base()
os.environ["ROS_DOMAIN_ID"] = str(_DOMAIN_BASE)
_domains = itertools.count()
# Nodes started by the tests keep their persistent result cache in this run's own ROS_HOME, not the user's.
os.environ["ROS_HOME"] = tempfile.mkdtemp(prefix="gra_ros_test_ros_home_")
atexit.register(shutil.rmtree, os.environ["ROS_HOME"], ignore_errors=True)

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "install"
SHARED_MESHES = REPO.parent / "shared" / "meshes"
CONFIG = REPO / "config"

# The test process is a consumer of gra_node's outputs and takes the Fast DDS profile the README gives consumers
# (it announces itself every 0.25 s, not every 3 s): without it, each node test waited ~2.5 s for this process's
# next announcement before it matched the gra_node it had just started. The executables under test run without it
# (product_env), with the middleware's defaults, as users run them. A profile the caller set is left alone.
PROFILE_VAR = "FASTRTPS_DEFAULT_PROFILES_FILE"
_CALLERS_PROFILE = os.environ.get(PROFILE_VAR)
if _CALLERS_PROFILE is None:
    os.environ[PROFILE_VAR] = str(CONFIG / "dds" / "prompt_rediscovery.xml")


def product_env(**extra: str) -> dict[str, str]:
    """The environment for a gra_ros executable under test: this process's, without the consumer profile the test
    side gave itself (the caller's own profile, if any, stays), plus ``extra``."""
    env = dict(os.environ, **extra)
    if _CALLERS_PROFILE is None and env.get(PROFILE_VAR) == os.environ[PROFILE_VAR]:
        env.pop(PROFILE_VAR)
    return env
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
