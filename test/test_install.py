"""The colcon install looks the way `ros2 run` and ament expect on a normal Jazzy install."""

from __future__ import annotations

import os

from conftest import INSTALL, REPO

EXECUTABLES = ["gra_node", "scene_publisher", "render_markers"]


def test_console_scripts_are_where_ros2_run_looks() -> None:
    for exe in EXECUTABLES:
        path = INSTALL / "gra_ros" / "lib" / "gra_ros" / exe
        assert path.is_file(), f"{path} missing"
        assert os.access(path, os.X_OK), f"{path} not executable"


def test_ament_index_and_share_files() -> None:
    share = INSTALL / "gra_ros" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "gra_ros").is_file()
    for rel in ["package.xml", "NOTICE.md", "config/gra.yaml", "config/gra.rviz",
                "config/end_effectors/parallel_gripper.yaml", "config/end_effectors/reflex_hand.yaml",
                "config/scenes/default_tabletop.yaml", "data/meshes/ycb_003_cracker_box.obj"]:
        assert (share / "gra_ros" / rel).is_file(), rel
    docs = sorted(p.name for p in (share / "gra_ros" / "msg_docs").glob("*.md"))
    assert docs == sorted(p.name for p in (REPO / "msg_docs").glob("*.md")) and docs


def test_ament_index_resolves_both_packages() -> None:
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert get_package_share_directory("gra_ros") == str(INSTALL / "gra_ros" / "share" / "gra_ros")
    assert get_package_prefix("gra_ros_interfaces") == str(INSTALL / "gra_ros_interfaces")
    assert (INSTALL / "gra_ros_interfaces" / "share" / "gra_ros_interfaces" / "srv" / "SelectEndEffector.srv").is_file()


def test_installed_package_is_the_one_imported() -> None:
    import gra_ros

    assert str(INSTALL) in gra_ros.__file__, gra_ros.__file__


def test_gra_yaml_holds_every_parameter_default() -> None:
    import yaml

    from gra_ros.node import PARAMETERS

    values = yaml.safe_load((REPO / "config" / "gra.yaml").read_text())["gra"]["ros__parameters"]
    assert set(values) == set(PARAMETERS)
    for name, (default, _) in PARAMETERS.items():
        assert values[name] == default, name
