"""Procedural meshes: NOCS normalization, determinism, variation, orientation vs NOCS means."""

import itertools
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from priorpose.errors import InvalidInputError, UnknownCategoryError
from priorpose.synth import CATEGORIES, generate_instance, load_user_mesh, sample_surface

MEAN_SHAPES = Path(__file__).resolve().parents[2] / "shared" / "data" / "nocs_mean_shapes.npy"


def _cube_rotations() -> list[np.ndarray]:
    rots = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            R = np.zeros((3, 3))
            R[range(3), perm] = signs
            if np.linalg.det(R) > 0:
                rots.append(R)
    return rots


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


@pytest.mark.parametrize("category", CATEGORIES)
def test_normalized_as_nocs(category):
    for seed in (0, 17):
        inst = generate_instance(category, seed)
        lo, hi = inst.mesh.bounds
        assert np.allclose((lo + hi) / 2, 0, atol=1e-9)
        assert abs(np.linalg.norm(hi - lo) - 1) < 1e-6
        assert inst.instance_id == f"{category}-{seed:06d}"
        assert inst.mesh.is_watertight


@pytest.mark.parametrize("category", CATEGORIES)
def test_deterministic_and_varied(category):
    a, b = generate_instance(category, 5), generate_instance(category, 5)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(sample_surface(a, 100, 3), sample_surface(b, 100, 3))
    extents = np.array([generate_instance(category, s).mesh.extents for s in range(8)])
    assert extents.std(0).max() > 0.01, "seeds should change the shape"


def test_mug_handle_on_plus_x():
    for seed in range(6):
        inst = generate_instance("mug", seed)
        v = inst.mesh.vertices
        front = v[v[:, 0] > v[:, 0].max() - 0.05]  # the +x end: the thin handle
        back = v[v[:, 0] < v[:, 0].min() + 0.05]  # the -x end: the round body wall
        assert np.ptp(front[:, 2]) < 0.5 * np.ptp(back[:, 2])
        assert np.array_equal(inst.handle_direction, [1.0, 0.0, 0.0])
        assert inst.params["handle_x_min"] < v[:, 0].max()


def test_unknown_category_lists_choices():
    with pytest.raises(UnknownCategoryError, match="bottle"):
        generate_instance("teapot", 0)


@pytest.mark.skipif(not MEAN_SHAPES.is_file(), reason=f"NOCS mean shapes not found at {MEAN_SHAPES}")
@pytest.mark.parametrize("category", CATEGORIES)
def test_orientation_matches_nocs_mean_shape(category):
    """Pooled samples of 16 instances fit the mean shape best without rotation.

    The mean shapes are re-centred on their tight box (the mug mean centres its body, not its
    box). For the y-symmetric categories, rotations that keep the y axis (and, for the
    top-bottom symmetric can, the flip) match equally well, so those may tie within 3%.
    """
    mean = np.load(MEAN_SHAPES)[CATEGORIES.index(category)]
    mean = mean - (mean.min(0) + mean.max(0)) / 2
    pts = np.concatenate([sample_surface(generate_instance(category, s), 256, s) for s in range(16)])
    rots = _cube_rotations()
    assert np.allclose(rots[0], np.eye(3))
    d = [_chamfer(pts @ R.T, mean) for R in rots]
    for R, dist in zip(rots[1:], d[1:]):
        y_image = R[:, 1]
        tied = (category in ("bottle", "bowl", "can") and np.allclose(y_image, [0, 1, 0])) or (
            category == "can" and np.allclose(np.abs(y_image), [0, 1, 0]))
        if tied:
            assert d[0] < dist * 1.03
        else:
            assert d[0] < dist, f"{category}: rotation {R.tolist()} fits better"


def test_load_user_mesh(tmp_path):
    import trimesh

    box = trimesh.creation.box(extents=[0.2, 0.1, 0.5])  # tallest along z
    box.apply_translation([3.0, 1.0, 2.0])
    path = tmp_path / "thing.ply"
    box.export(path)
    inst = load_user_mesh(path, "can", declared_up="z")
    lo, hi = inst.mesh.bounds
    assert np.allclose((lo + hi) / 2, 0, atol=1e-9)
    assert abs(np.linalg.norm(hi - lo) - 1) < 1e-6
    assert np.argmax(inst.mesh.extents) == 1  # the declared up axis became y
    with pytest.raises(InvalidInputError, match="Valid"):
        load_user_mesh(path, "can", declared_up="up")
