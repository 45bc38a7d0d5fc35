"""Stage results → Package: registered images only, remapped correspondences, flags the renderer trusts."""

from __future__ import annotations

import numpy as np

from proto.manifest import new_manifest
from proto.package import SP_UNUSABLE, read_package, write_package
from tests.worker.test_warp_operators import _fake_inputs, _run_stage
from worker.artifacts import Correspondences, DepthSamples, SkyResult
from worker.package_arrays import build_package, group_median, manifest_sections, superpixel_centroids
from worker.stages import warp_operators


def _results(registered_second: bool):
    deps = _fake_inputs(registered=registered_second)
    deps["warp_operators"] = _run_stage(warp_operators.Config(), deps)
    deps["depth_samples"] = DepthSamples(images=[s.samples for s in deps["depth_synthesis"].images])
    deps["correspondences"] = Correspondences(edges=np.array([[0, 1, 1, 2], [0, 5, 1, 7]], np.int32))
    deps["sky"] = SkyResult(ran=[True, False], reason=["sky found", "no sky"], masks=[None, None],
                            sky_depth=[100.0, 0.0])
    return deps


def test_group_median_and_centroids():
    med = group_median(np.array([0, 0, 0, 2, 2, -1]), np.array([3.0, 1.0, 2.0, 5.0, 7.0, 99.0]), 4)
    np.testing.assert_allclose(med, [2.0, 0.0, 6.0, 0.0])
    labels = np.array([[0, 0, 1], [0, 0, 1]])
    np.testing.assert_allclose(superpixel_centroids(labels, 2), [[0.5, 0.5], [2.0, 0.5]])


def test_package_of_a_build_round_trips_and_marks_unusable(tmp_path):
    results = _results(registered_second=True)
    pkg = build_package(results)
    assert [im.name for im in pkg.images] == ["a.jpg", "b.jpg"]
    a = pkg.images[0]
    assert a.sp_flags[3] & SP_UNUSABLE and a.sp_median_depth[3] == 0
    assert a.sp_has_correspondence[[1, 5]].all() and a.sp_has_correspondence.sum() == 2
    assert pkg.images[1].sp_has_correspondence[[2, 7]].all()
    np.testing.assert_allclose(a.sp_median_depth[a.grid_shape[:, 0] > 0], 3.0)
    assert len(pkg.points) == 800  # MVS samples of both images, back-projected
    doc = write_package(tmp_path, pkg, new_manifest([], {}, **manifest_sections(results)))
    assert doc["effects"]["sky"][0] == {"image": "a.jpg", "ran": True, "reason": "sky found"}
    assert read_package(tmp_path).images[1].name == "b.jpg"


def test_unregistered_images_are_left_out_with_their_correspondences():
    pkg = build_package(_results(registered_second=False))
    assert [im.name for im in pkg.images] == ["a.jpg"]
    assert len(pkg.correspondences) == 0


def test_publish_writes_the_full_package_when_warps_exist(tmp_path):
    from worker.pipeline import Pipeline
    from worker.publish import publish_build

    results = _results(registered_second=True)
    pipe = Pipeline(stages=[], cache_dir=tmp_path / "cache", timings={"warp_operators": 0.05})
    doc = publish_build(tmp_path, pipe, results)
    loaded = read_package(tmp_path)
    assert loaded.manifest == doc and len(doc["images"]) == 2 and doc["timings"]["warp_operators"] == 0.05
    assert doc["effects"]["sky"][1]["reason"] == "no sky" and "warp_stats" in doc
