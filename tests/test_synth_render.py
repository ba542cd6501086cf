"""Scenes and raycast rendering: depth, masks and NOCS agree with the posed meshes."""

import numpy as np
import pytest
import trimesh

from priorpose.core.pose import ObjectPose
from priorpose.errors import InvalidInputError
from priorpose.synth import SPLITS, DepthNoise, instance_seed, render_scene, sample_scene
from priorpose.synth.render import pixel_rays


@pytest.fixture(scope="module")
def rendered():
    scene = sample_scene(11, n_objects=(4, 4), n_distractors=(1, 1))
    return render_scene(scene, DepthNoise.none())


def _points(r, k):
    v, u = np.nonzero(r.instance_mask == k)
    return r.frame.intrinsics.backproject(u, v, r.depth_clean[v, u]), v, u


def test_depth_lies_on_posed_mesh(rendered):
    assert np.array_equal(rendered.frame.depth, rendered.depth_clean)
    for k, obj in enumerate(rendered.scene.objects, start=1):
        pts, _, _ = _points(rendered, k)
        if len(pts) == 0:
            continue
        posed = trimesh.Trimesh(obj.vertices_cam(), obj.instance.mesh.faces, process=False)
        sub = pts[:: max(1, len(pts) // 300)]
        _, dist, _ = trimesh.proximity.closest_point(posed, sub)
        assert dist.max() < 1e-3, f"object {k} ({obj.category})"


def test_nocs_map_equals_cam_to_nocs(rendered):
    n_checked = 0
    for gt in rendered.objects:
        pts, v, u = _points(rendered, gt.instance_id)
        if gt.is_distractor:
            assert np.isnan(rendered.nocs_map[v, u]).all()
            continue
        pose = ObjectPose(gt.category, gt.rotation, gt.translation, gt.size)
        expect = pose.cam_to_nocs(pts)
        assert np.abs(rendered.nocs_map[v, u] - expect).max() < 1e-4
        n_checked += len(pts)
    assert n_checked > 100
    assert np.isnan(rendered.nocs_map[rendered.instance_mask == 255]).all()


def test_mask_agrees_with_geometry(rendered):
    scene = rendered.scene
    import open3d as o3d

    rs = o3d.t.geometry.RaycastingScene()
    for obj in scene.objects:
        rs.add_triangles(o3d.core.Tensor(obj.vertices_cam().astype(np.float32)),
                         o3d.core.Tensor(np.asarray(obj.instance.mesh.faces, dtype=np.uint32)))
    hit = rs.cast_rays(o3d.core.Tensor(pixel_rays(scene.intrinsics)))
    t = hit["t_hit"].numpy()
    on_obj = rendered.instance_mask != 255
    # every object pixel is an object hit at the same depth; the table hides nothing in front
    assert np.isfinite(t[on_obj]).all()
    assert np.allclose(t[on_obj], rendered.depth_clean[on_obj], atol=1e-5)
    gid = hit["geometry_ids"].numpy()
    assert np.array_equal(gid[on_obj] + 1, rendered.instance_mask[on_obj])
    assert {o.instance_id for o in rendered.objects} == set(range(1, len(scene.objects) + 1))
    dets = rendered.detections()
    assert all(d.category != "distractor" for d in dets)


def test_objects_rest_on_table_upright(rendered):
    T = rendered.scene.T_world_from_cam
    for obj in rendered.scene.objects:
        p_w = obj.vertices_cam() @ T[:3, :3].T + T[:3, 3]
        assert abs(p_w[:, 2].min()) < 1e-6
        y_world = T[:3, :3] @ obj.rotation[:, 1]
        assert np.allclose(y_world, [0, 0, 1], atol=1e-9)
        assert np.isclose(obj.scale, np.linalg.norm(obj.size))


def test_deterministic_for_seed():
    a = render_scene(sample_scene(3), DepthNoise())
    b = render_scene(sample_scene(3), DepthNoise())
    assert np.array_equal(a.frame.color, b.frame.color)
    assert np.array_equal(a.frame.depth, b.frame.depth)
    assert np.array_equal(a.instance_mask, b.instance_mask)


def test_splits_are_disjoint():
    ranges = sorted(SPLITS.values())
    assert all(a[1] <= b[0] for a, b in zip(ranges, ranges[1:]))
    ids = {}
    for split in ("train", "test"):
        ids[split] = {o.model_id for s in range(20) for o in sample_scene(s, split=split).objects
                      if not o.is_distractor}
        lo, hi = SPLITS[split]
        assert all(lo <= instance_seed(split, s, i) < hi for s in range(50) for i in range(6))
    assert ids["train"] and ids["test"] and not ids["train"] & ids["test"]
    with pytest.raises(InvalidInputError, match="Valid"):
        sample_scene(0, split="holdout")


def test_noise_model_statistics():
    scene = sample_scene(21, n_objects=(3, 3))
    clean = render_scene(scene, DepthNoise.none()).frame.depth
    cfg = DepthNoise(std_base=0.002, std_z2=0.004, edge_dropout=0.0, n_holes=0.0, quantization=0.0)
    noisy = render_scene(scene, cfg).frame.depth
    valid = clean > 0
    res = (noisy - clean)[valid] / cfg.std_at(clean[valid])
    assert abs(res.std() - 1) < 0.05 and abs(res.mean()) < 0.05
    q = render_scene(scene, DepthNoise()).frame.depth
    qv = q[q > 0]
    assert np.allclose(qv * 1000, np.round(qv * 1000), atol=2e-3)  # 1 mm steps
    heavy = render_scene(scene, DepthNoise.heavy()).frame.depth
    holes_default = np.mean((q == 0) & valid)
    holes_heavy = np.mean((heavy == 0) & valid)
    assert holes_heavy > holes_default > 0


def test_mug_handle_visibility():
    fracs = []
    for s in range(40):
        scene = sample_scene(s, n_objects=(1, 1), n_distractors=0, categories=("mug",))
        if not scene.objects:
            continue
        gt = render_scene(scene).objects[0]
        fracs.append(gt.handle_visible_fraction)
        assert gt.handle_visible == (gt.handle_visible_fraction >= 0.2)
    fracs = np.array(fracs)
    assert (fracs > 0.5).any() and (fracs < 0.2).any()  # some views see it, some do not
    assert (fracs <= 1.0).all()
