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


def test_gra_yaml_is_generated_from_the_parameter_spec() -> None:
    import yaml

    from gra_ros.params import SPECS, yaml_text

    text = (REPO / "config" / "gra.yaml").read_text()
    assert text == yaml_text(), "config/gra.yaml is stale: regenerate it with gra_ros.params.yaml_text()"
    values = yaml.safe_load(text)["/**"]["ros__parameters"]  # '/**': any node name, any namespace
    assert values == {s.name: s.default for s in SPECS}


def test_readme_parameter_table_names_every_parameter_and_its_default() -> None:
    from gra_ros.params import SPECS

    rows = [line for line in (REPO / "README.md").read_text().splitlines() if line.startswith("| `")]
    for s in SPECS:
        row = next((r for r in rows if f"`{s.name}`" in r.split("|")[1]), None)
        assert row is not None, f"README's parameter table has no row for {s.name}"
        names = [n.strip(" `") for n in row.split("|")[1].split(",")]
        defaults = [d.strip(" `") for d in row.split("|")[2].split(",")]
        shown = defaults[names.index(s.name)] if len(defaults) == len(names) else defaults[0]
        if s.kind in ("double", "integer"):
            assert float(shown) == s.default, (s.name, shown)
        else:
            assert shown == (f'[{", ".join(chr(34) + v + chr(34) for v in s.default)}]' if s.kind == "string_array"
                             else s.default or '""'), (s.name, shown)


def test_every_package_xml_key_exists_in_the_rosdep_database() -> None:
    """`rosdep install --from-paths src` fails on a key the database does not know (python3-fcl-pip did)."""
    import xml.etree.ElementTree as ET

    known = {line.strip() for line in (REPO / "test" / "data" / "rosdep_keys.txt").read_text().splitlines()
             if line.strip() and not line.startswith("#")}
    workspace = {"gra_ros_interfaces"}  # built from this repository
    for xml in (REPO / "package.xml", REPO / "gra_ros_interfaces" / "package.xml"):
        root = ET.parse(xml).getroot()
        keys = [e.text.strip() for e in root if e.tag.endswith("depend") and e.text]
        unknown = sorted(set(keys) - known - workspace)
        assert not unknown, f"{xml.name}: rosdep keys not in the rosdep database: {unknown}"
