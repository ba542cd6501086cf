import numpy as np
import pytest
import torch
from test_data_helpers import patch_scene

from priorpose.core.prior import NOCS_CATEGORIES, CategoryPrior, default_symmetry
from priorpose.data import nocs_format as nf
from priorpose.data.samples import Augment, ObjectSampleDataset, canonicalize_symmetric_rotation
from priorpose.geometry.rotations import random_rotation


def _priors():
    rng = np.random.default_rng(0)
    return {c: CategoryPrior(c, rng.uniform(-0.3, 0.3, (256, 3)), default_symmetry(c))
            for c in NOCS_CATEGORIES}


@pytest.fixture()
def root(tmp_path):
    for i in range(2):
        nf.write_frame(tmp_path / "train", f"00000/{i:04d}", patch_scene(seed=i))
    return tmp_path


def _reconstruct(item):
    R, t, s = item["rotation"].double(), item["translation"].double(), item["scale"].double()
    return s * item["nocs"].double() @ R.T + t


def test_items_follow_the_contract(root):
    ds = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32,
                             n_prior_points=128, min_points=16)
    assert len(ds) == 4 and sum(ds.skipped.values()) == 0
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    shapes = {k: tuple(v.shape) for k, v in batch.items()}
    assert shapes == {
        "points": (2, 64, 3), "crop": (2, 3, 32, 32), "crop_index": (2, 64),
        "category_id": (2,), "prior": (2, 128, 3), "rotation": (2, 3, 3),
        "translation": (2, 3), "size": (2, 3), "scale": (2,), "nocs": (2, 64, 3),
        "model": (2, 1024, 3), "handle_visible": (2,), "sym": (2,)}
    assert batch["crop"].dtype == torch.float32 and batch["crop"].max() <= 1
    assert batch["crop_index"].dtype == torch.int64 and batch["crop_index"].max() < 32 * 32
    assert batch["handle_visible"].dtype == torch.bool
    cats = [NOCS_CATEGORIES[int(c)] for c in batch["category_id"]]
    assert cats == ["mug", "bowl"] and batch["sym"].tolist() == [0, 1]
    # deterministic without augmentation
    torch.testing.assert_close(ds[1]["points"], ds[1]["points"])
    for i in range(len(ds)):
        it = ds[i]
        torch.testing.assert_close(_reconstruct(it), it["points"].double(), atol=1e-5, rtol=0)
        np.testing.assert_allclose(it["scale"], np.linalg.norm(it["size"]), rtol=1e-5)


def test_nocs_labels_agree_with_the_coord_map(root):
    ds = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32, min_points=16,
                             canonicalize_symmetric=False)
    it = ds[0]
    fr = nf.read_frame(ds.items[0].ref)
    uv = np.rint(fr.frame.intrinsics.project(it["points"].numpy())).astype(int)
    coord = fr.nocs_map[uv[:, 1], uv[:, 0]]
    assert np.abs(coord - it["nocs"].numpy()).max() < 1.5 / 255 + 1e-4


def test_augmentation_keeps_labels_consistent(root):
    aug = Augment()
    ds = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32, min_points=16,
                             augment=aug)
    plain = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32,
                                min_points=16)
    torch.manual_seed(0)
    for i in range(len(ds)):
        it, ref = ds[i], plain[i]
        err = (_reconstruct(it) - it["points"].double()).abs().max()
        assert err <= aug.jitter_clip + 1e-5
        assert not torch.allclose(it["rotation"], ref["rotation"], atol=1e-3)
        k = it["size"] / ref["size"]
        assert torch.all((k >= 0.8 - 1e-5) & (k <= 1.2 + 1e-5))
        assert (it["translation"] - ref["translation"]).abs().max() <= 0.02 + 1e-5
        # the model is stretched like the observation: still NOCS-normalized (box diagonal 1)
        if not it["sym"]:  # (a canonicalizing y rotation changes the axis-aligned box)
            assert 0.99 < float(torch.linalg.norm(it["model"].amax(0) - it["model"].amin(0))) < 1.01
        assert it["crop"].min() >= 0 and it["crop"].max() <= 1


def test_symmetric_labels_are_canonical(root):
    ds = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32, min_points=16,
                             augment=Augment())
    for i in range(len(ds)):
        it = ds[i]
        v = -it["rotation"].double().T @ it["translation"].double()
        if it["sym"]:
            assert abs(float(v[0])) < 1e-5 and float(v[2]) > 0
    rng = np.random.default_rng(1)
    for _ in range(20):
        R, t = random_rotation(rng), rng.normal(size=3)
        R_y = canonicalize_symmetric_rotation(R, t)
        np.testing.assert_allclose((R @ R_y)[:, 1], R[:, 1], atol=1e-12)  # y axis kept
        v = -(R @ R_y).T @ t
        assert abs(v[0]) < 1e-9 and v[2] > 0


def test_small_objects_are_skipped_with_a_count(root):
    ds = ObjectSampleDataset(root, priors=_priors(), min_points=10**6)
    assert len(ds) == 0 and ds.skipped["fewer than 1000000 points"] == 4


def test_a_frame_whose_depth_fails_the_checks_is_skipped_and_the_cache_builds(root, tmp_path):
    """A rendered frame whose depth is implausible (a camera 15 mm from an object, as
    SynthNOCS train 00123/0005) is skipped by the index as unreadable, so building the sample
    cache does not stop on it; the other frame's objects are served."""
    from PIL import Image

    from priorpose.data import samples

    samples._INDEX_CACHE.clear()
    depth = root / "train" / "00000" / "0001_depth.png"
    d = np.asarray(Image.open(depth))
    Image.fromarray(np.where(d > 0, 15, 0).astype(np.uint16)).save(depth)  # 15 mm everywhere
    ds = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32, min_points=16,
                             cache_dir=tmp_path / "cache")
    assert len(ds) == 2 and ds.skipped["unreadable frame"] == 1
    ds.use_sample_cache(variants=1, progress=False)
    assert all(np.isfinite(ds[i]["points"].numpy()).all() for i in range(len(ds)))


def test_frame_groups_name_each_items_frame_and_the_index_is_reused(root):
    from priorpose.data import samples

    samples._INDEX_CACHE.clear()
    ds = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32, min_points=16)
    assert ds.frame_groups() == [0, 0, 1, 1]  # two objects in each of the two frames
    assert [it.ref for it in ds.items[:2]] == [ds.items[0].ref] * 2
    assert len(samples._INDEX_CACHE) == 1
    again = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32, min_points=16)
    assert again.items == ds.items and len(samples._INDEX_CACHE) == 1
    # a different filter is indexed anew, and skip counts come back from the cache too
    strict = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32,
                                 min_points=10**6)
    assert len(strict) == 0 and sum(strict.skipped.values()) == 4
    assert len(samples._INDEX_CACHE) == 2
    ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32, min_points=10**6)
    assert sum(strict.skipped.values()) == 4  # the cached counter is not mutated by reuse


def test_read_frame_without_coord_skips_the_nocs_map_only(root):
    ref = nf.list_frames(root / "train")[0]
    full, light = nf.read_frame(ref), nf.read_frame(ref, with_coord=False)
    assert full.nocs_map is not None and light.nocs_map is None
    assert [o.instance_id for o in light.objects] == [o.instance_id for o in full.objects]
    np.testing.assert_array_equal(light.frame.depth, full.frame.depth)
    np.testing.assert_array_equal(light.instance_mask, full.instance_mask)


def test_mask_augmentation_dilates_or_erodes_and_is_off_by_default():
    mask = np.zeros((40, 40), bool)
    mask[10:30, 12:28] = True
    rng = np.random.default_rng(0)
    assert Augment().mask(mask, rng) is mask
    state = rng.bit_generator.state
    Augment(mask_prob=0.0, mask_dilate_px=3).mask(mask, rng)
    assert rng.bit_generator.state == state  # disabled: no random draw (old runs resume)
    grown = Augment(mask_prob=1.0, mask_dilate_px=3).mask(mask, rng)
    assert grown.sum() > mask.sum() and grown[mask].all()
    assert not grown[:6].any()  # at most 3 px
    shrunk = Augment(mask_prob=1.0, mask_erode_px=2).mask(mask, rng)
    assert shrunk.sum() < mask.sum() and mask[shrunk].all()
    tiny = np.zeros((40, 40), bool)
    tiny[5:8, 5:8] = True
    assert Augment(mask_prob=1.0, mask_erode_px=2).mask(tiny, rng) is tiny  # would vanish
    sizes = {int(Augment(mask_prob=1.0, mask_dilate_px=2, mask_erode_px=2).mask(mask, rng).sum())
             for _ in range(20)}
    assert min(sizes) < mask.sum() < max(sizes)  # both directions drawn


def test_dataset_with_mask_augmentation_keeps_exact_pose_labels(root):
    aug = Augment(mask_prob=1.0, mask_dilate_px=2, rotation_deg=0, translation_m=0,
                  scale_range=(1, 1), jitter_sigma=0)
    ds = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32, min_points=16,
                             augment=aug)
    plain = ObjectSampleDataset(root, priors=_priors(), n_points=64, crop_size=32,
                                min_points=16)
    it, ref = ds[0], plain[0]
    torch.testing.assert_close(it["rotation"], ref["rotation"])
    torch.testing.assert_close(it["translation"], ref["translation"])
    torch.testing.assert_close(_reconstruct(it), it["points"].double(), atol=1e-5, rtol=0)


def test_mugs_with_a_hidden_handle_can_train_as_symmetric(root):
    kw = dict(priors=_priors(), n_points=64, crop_size=32, min_points=16)
    plain = ObjectSampleDataset(root, **kw)
    sym = ObjectSampleDataset(root, hidden_handle_symmetric=True, **kw)
    mugs = [i for i, it in enumerate(plain.items) if it.category == "mug"]
    assert mugs
    for i in mugs:
        a, b = plain[i], sym[i]
        fr = nf.read_frame(plain.items[i].ref)
        hidden = not next(o for o in fr.objects
                          if o.instance_id == plain.items[i].instance_id).handle_visible
        assert int(a["sym"]) == 0 and int(b["sym"]) == int(hidden)
        if hidden:  # canonicalized like a symmetric category: the camera on the +z side
            v = -(b["rotation"].double().T @ b["translation"].double())
            assert abs(float(v[0])) < 1e-5 and float(v[2]) > 0
            torch.testing.assert_close(_reconstruct(b), b["points"].double(), atol=1e-5, rtol=0)
        else:
            torch.testing.assert_close(a["rotation"], b["rotation"])
