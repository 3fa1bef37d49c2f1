"""ament_python packaging of gra_ros: console scripts in lib/gra_ros, data under share/gra_ros."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "gra_ros"
HERE = Path(__file__).resolve().parent


def tree(folder: str) -> list[tuple[str, list[str]]]:
    """Every file below ``folder`` as data_files entries that keep the folder layout under share/gra_ros."""
    entries: dict[str, list[str]] = {}
    for path in sorted((HERE / folder).rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            rel = path.relative_to(HERE)
            entries.setdefault(str(Path("share") / PACKAGE / rel.parent), []).append(str(rel))
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml", "NOTICE.md"]),
        *tree("config"),
        *tree("msg_docs"),
        *tree("data"),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="gra_ros maintainers",
    maintainer_email="gra-ros@example.com",
    description="Geometric Reachability Analysis for grasp planning in cluttered scenes, as a ROS 2 node.",
    license="BSD-3-Clause",
    entry_points={
        "console_scripts": [
            "gra_node = gra_ros.entry:gra_node",
            "scene_publisher = gra_ros.entry:scene_publisher",
            "render_markers = gra_ros.entry:render_markers",
            "precompute = gra_ros.tools.precompute:entry",
        ],
    },
)
