"""The user's own meshes in scenes and datasets: folders, units, sizes, class tables."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from priorpose.data.generate import GenerationConfig, generate
from priorpose.data.nocs_format import list_frames, read_frame, write_frame
from priorpose.errors import DatasetError, InvalidInputError
from priorpose.synth import UserMeshSet, load_user_mesh, render_scene, sample_scene
from priorpose.synth.meshes.user import canonical_up


@pytest.fixture()
def meshes(tmp_path):
    root = tmp_path / "meshes"
    (root / "tall" / "sub").mkdir(parents=True)
    (root / "flat").mkdir()
    trimesh.creation.box(extents=[4.0, 3.0, 12.0]).export(root / "tall" / "a.obj")  # cm, z up
    trimesh.creation.box(extents=[5.0, 5.0, 15.0]).export(root / "tall" / "sub" / "a.ply")
    for k in range(4):
        trimesh.creation.box(extents=[20.0 + k, 10.0, 3.0]).export(root / "flat" / f"p{k}.stl")
    return root


def test_folders_are_categories_with_unique_model_ids(meshes):
    s = UserMeshSet.from_folder(meshes, up="+z")
    assert s.categories == ("flat", "tall") and s.up == "z" and s.unit is None
    ids = [i.instance_id for i in s.instances()]
    assert ids == ["flat-p0", "flat-p1", "flat-p2", "flat-p3", "tall-a", "tall-a-2"]
    assert json.loads(json.dumps(s.recipe()))["files"]["tall"] == ["tall/a.obj", "tall/sub/a.ply"]
    one = UserMeshSet.from_folder(meshes / "tall", category="bottle")
    assert one.categories == ("bottle",) and len(one.instances()) == 2
    with pytest.raises(InvalidInputError, match="'distractor'"):
        UserMeshSet.from_folder(meshes / "tall", category="distractor")
    assert canonical_up("+X") == "x" and canonical_up("-z") == "-z"


def test_metric_size_follows_the_unit_and_a_wrong_unit_is_refused(meshes):
    inst = load_user_mesh(meshes / "tall" / "a.obj", "tall", "+z", unit="cm")
    np.testing.assert_allclose(inst.metric_size, [0.04, 0.12, 0.03], atol=1e-9)  # y = file z
    assert abs(np.linalg.norm(inst.mesh.extents) - 1) < 1e-9  # the mesh itself stays NOCS
    assert load_user_mesh(meshes / "tall" / "a.obj", "tall").metric_size is None
    with pytest.raises(InvalidInputError, match=r"13 m across .*in 'cm' it is 0.13 m"):
        load_user_mesh(meshes / "tall" / "a.obj", "tall", unit="m")
    with pytest.raises(InvalidInputError, match="Valid"):
        load_user_mesh(meshes / "tall" / "a.obj", "tall", unit="inch")


def test_scenes_keep_metric_sizes_and_draw_categories_evenly(meshes):
    s = UserMeshSet.from_folder(meshes, up="z", unit="cm")
    sizes = {i.instance_id: i.metric_size for i in s.instances()}
    counts = {"flat": 0, "tall": 0}
    for seed in range(30):  # 4 flat meshes, 2 tall ones: still half and half by category
        scene = sample_scene(seed, split="train", n_objects=2, n_distractors=1,
                             user_meshes=s.instances())
        for o in scene.objects:
            if o.is_distractor:
                continue
            counts[o.category] += 1
            np.testing.assert_allclose(o.size, sizes[o.model_id])
    assert 0.3 < counts["flat"] / sum(counts.values()) < 0.7


def test_a_user_mug_is_labelled_with_its_handle_visible(meshes):
    mug = load_user_mesh(meshes / "tall" / "a.obj", "mug", "z")
    r = render_scene(sample_scene(0, split="test", n_objects=1, n_distractors=0,
                                  user_meshes=[mug]), nthreads=1)
    assert [o.handle_visible for o in r.objects] == [True]


def test_datasets_carry_their_class_table(meshes, tmp_path):
    s = UserMeshSet.from_folder(meshes, up="z", unit="cm")
    from priorpose.core.camera import CameraIntrinsics

    cam = CameraIntrinsics(144.0, 144.0, 79.5, 59.5, 160, 120)
    cfg = GenerationConfig("val", frames=2, seed=3, intrinsics=cam, meshes=s, noise=False)
    assert cfg.categories == ("flat", "tall") and cfg.class_names == ("flat", "tall")
    man = generate(tmp_path / "d", cfg, progress=False)
    assert set(man["per_category"]) == {"flat", "tall"}
    refs = list_frames(tmp_path / "d")
    assert {r.categories for r in refs} == {("flat", "tall")}
    labelled = [o for r in refs for o in read_frame(r).labeled_objects]
    assert labelled and {o.category for o in labelled} <= {"flat", "tall"}
    assert all(o.class_id == ("flat", "tall").index(o.category) + 1 for o in labelled)
    generate(tmp_path / "d", cfg, progress=False)  # resumes: same recipe
    with pytest.raises(InvalidInputError, match="differ from the meshes"):
        GenerationConfig("val", frames=2, seed=3, meshes=s, categories=("mug",))
    # a frame with an object outside the class table is refused
    r = render_scene(sample_scene(0, cam, split="test", n_objects=1, n_distractors=0),
                     nthreads=1)
    with pytest.raises(DatasetError, match="not in the class table"):
        write_frame(tmp_path / "x", "0000", r, ("flat", "tall"))
    # a SynthNOCS-like frame writes no class table and reads as NOCS classes
    write_frame(tmp_path / "n", "0000", r)
    assert not (tmp_path / "n" / "categories.json").exists()
    assert read_frame(list_frames(tmp_path / "n")[0]).labeled_objects[0].category == \
        r.objects[0].category
    (tmp_path / "n" / "categories.json").write_text('{"categories": ["a", "a"]}')
    with pytest.raises(DatasetError, match="unique"):
        list_frames(tmp_path / "n")


@pytest.mark.parametrize("up, axes", [
    ("+y", (0, 1, 2)), ("-y", (0, 1, 2)), ("+z", (0, 2, 1)), ("-z", (0, 2, 1)),
    ("+x", (1, 0, 2)), ("-x", (1, 0, 2)),
])
def test_up_axis_convention(tmp_path, up, axes):
    """canonical (x, y, z) = file (x, z, -y) for +z etc. (docs/training.md): extents and the
    direction of a marker cube placed on the file's +x, +y, +z sides."""
    box = trimesh.creation.box(extents=[1.0, 2.0, 3.0])
    marks = []
    for a in range(3):
        m = trimesh.creation.box(extents=[0.1] * 3)
        m.apply_translation(np.eye(3)[a] * ([1.0, 2.0, 3.0][a] / 2 + 0.05))
        marks.append(m)
    trimesh.util.concatenate([box, *marks]).export(tmp_path / "m.ply")
    inst = load_user_mesh(tmp_path / "m.ply", "thing", up)
    ext = np.asarray(inst.mesh.extents) / np.asarray(inst.mesh.extents).max()
    np.testing.assert_allclose(ext, (np.array([1.1, 2.1, 3.1]) / 3.1)[list(axes)], atol=1e-6)
    signed = {"+y": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "-y": [[1, 0, 0], [0, -1, 0], [0, 0, -1]],
              "+z": [[1, 0, 0], [0, 0, 1], [0, -1, 0]], "-z": [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
              "+x": [[0, -1, 0], [1, 0, 0], [0, 0, 1]], "-x": [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]}
    R = np.array(signed[up], dtype=float)  # canonical = R @ file
    v = np.asarray(inst.mesh.vertices)
    for a in range(3):  # the marker on the file's +a face ends up on the R @ e_a side:
        d = R @ np.eye(3)[a]  # the farthest vertices there are the marker's small outer face,
        top = v[v @ d > (v @ d).max() - 1e-6]  # on the other side a whole face of the box
        bottom = v[-v @ d > (-v @ d).max() - 1e-6]
        assert np.ptp(top, 0).sum() < 0.5 * np.ptp(bottom, 0).sum()
