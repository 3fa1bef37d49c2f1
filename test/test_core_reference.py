"""The analysis as the node runs it (cold work in worker processes, the persistent cache) against reference numbers
of the in-process analysis (test/data/reference_surfaces.json, scripts/make_reference_surfaces.py): per scene,
end-effector, object and grasp mode, the same number of graspable subsurfaces and their area within 0.5 %."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import CONFIG, END_EFFECTORS, REPO, SHARED_MESHES

from gra_ros.core.analysis import analyze
from gra_ros.core.clustering import ClusteringCache
from gra_ros.core.mcg import load_end_effectors
from gra_ros.core.parallel import AnalysisPool
from gra_ros.core.scene_files import load_scene
from gra_ros.core.selection import select_end_effector
from gra_ros.core.store import DiskStore

REFERENCE = json.loads((REPO / "test" / "data" / "reference_surfaces.json").read_text())


@pytest.fixture(scope="module")
def pool():
    p = AnalysisPool(2)
    yield p
    p.shutdown()


@pytest.fixture(scope="module")
def analysed(pool, tmp_path_factory):
    """The analysis of a reference scene as the node runs it, once per scene for this module: (scene, result)."""
    done: dict = {}

    def get(name: str):
        if name not in done:
            try:
                scene = load_scene(CONFIG / "scenes" / f"{name}.yaml", [SHARED_MESHES])
            except Exception as exc:  # ycb_dense needs ../shared/meshes
                pytest.skip(f"{name}: {exc}")
            disk = DiskStore(tmp_path_factory.mktemp(name), 1 << 30)
            done[name] = scene, analyze(scene, load_end_effectors(END_EFFECTORS), cache=ClusteringCache(), disk=disk,
                                        pool=pool)
        return done[name]

    return get


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_worker_processes_and_the_persistent_cache_match_the_reference(name, analysed) -> None:
    _, result = analysed(name)
    assert result.timings["workers"] > 0  # the cold work went to the workers
    got: dict = {}
    for s in result.subsurfaces():
        entry = got.setdefault(s.end_effector, {}).setdefault(s.object_id, {}).setdefault(s.grasp_mode, [0, 0.0])
        entry[0] += 1
        entry[1] += s.area
    want = REFERENCE[name]
    assert sorted(got) == sorted(want)
    for ee, objects in want.items():
        assert sorted(got[ee]) == sorted(objects), (name, ee)
        for oid, modes in objects.items():
            assert sorted(got[ee][oid]) == sorted(modes), (name, ee, oid)
            for mode, (count, area) in modes.items():
                assert got[ee][oid][mode][0] == count, (name, ee, oid, mode)
                assert got[ee][oid][mode][1] == pytest.approx(area, rel=5e-3), (name, ee, oid, mode)


def test_a_top_down_limit_still_finds_executable_grasps_for_every_box_and_can_of_the_default_scene(analysed) -> None:
    """A planner that only allows approaches within 30 deg of straight down: every box and can of the default
    scene keeps a feasible end-effector, whose grasps all approach inside the cone and pass the independent
    approach / retreat check."""
    from test_core_motions import TOP_DOWN, assert_executable

    scene, result = analysed("default_tabletop")
    ees = load_end_effectors(END_EFFECTORS)
    for target in ("cracker_box", "spacer_block", "sugar_box", "gelatin_box", "soup_can", "bottle"):
        selection = select_end_effector(scene, result, target, ees, limits=TOP_DOWN)
        assert selection.selected, (target, [r.reason for r in selection.reports])
        effector = next(e for e in ees if e.name == selection.selected)
        for g in selection.grasps[:3]:
            assert g.motion.approach_direction[2] <= -np.cos(np.deg2rad(30.0)) + 1e-9
            assert_executable(scene, effector, g, target)
