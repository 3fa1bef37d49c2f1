"""The analysis as the node runs it (cold work in worker processes, the persistent cache) against reference numbers
of the in-process analysis (test/data/reference_surfaces.json, scripts/make_reference_surfaces.py): per scene,
end-effector, object and grasp mode, the same number of graspable subsurfaces and their area within 0.5 %."""

from __future__ import annotations

import json

import pytest
from conftest import CONFIG, END_EFFECTORS, REPO, SHARED_MESHES

from gra_ros.core.analysis import analyze
from gra_ros.core.clustering import ClusteringCache
from gra_ros.core.mcg import load_end_effectors
from gra_ros.core.parallel import AnalysisPool
from gra_ros.core.scene_files import load_scene
from gra_ros.core.store import DiskStore

REFERENCE = json.loads((REPO / "test" / "data" / "reference_surfaces.json").read_text())


@pytest.fixture(scope="module")
def pool():
    p = AnalysisPool(2)
    yield p
    p.shutdown()


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_worker_processes_and_the_persistent_cache_match_the_reference(name, pool, tmp_path) -> None:
    try:
        scene = load_scene(CONFIG / "scenes" / f"{name}.yaml", [SHARED_MESHES])
    except Exception as exc:  # ycb_dense needs ../shared/meshes
        pytest.skip(f"{name}: {exc}")
    ees = load_end_effectors(END_EFFECTORS)
    result = analyze(scene, ees, cache=ClusteringCache(), disk=DiskStore(tmp_path, 1 << 30), pool=pool)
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
