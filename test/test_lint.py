"""Lint: ruff over all Python code of the repository (the ament_flake8 role)."""

from __future__ import annotations

import shutil
import subprocess

from conftest import REPO


def test_ruff_clean() -> None:
    ruff = shutil.which("ruff")
    assert ruff, "ruff is pinned in requirements/python.txt; run scripts/setup"
    targets = ["gra_ros", "test", "setup.py", *[str(p) for p in (REPO / "scripts").glob("*.py")]]
    result = subprocess.run([ruff, "check", *targets], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
