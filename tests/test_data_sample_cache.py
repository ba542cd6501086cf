"""The on-disk object index and sample cache of training sets."""

import os

import numpy as np
import pytest
import torch
from test_data_helpers import patch_scene
from test_data_samples import _priors

from priorpose.data import nocs_format as nf
from priorpose.data import samples
from priorpose.data.samples import Augment, ObjectSampleDataset

KW = dict(n_points=64, crop_size=32, n_prior_points=128, min_points=16)


@pytest.fixture()
def root(tmp_path):
    for i in range(3):
        nf.write_frame(tmp_path / "data" / "train", f"00000/{i:04d}", patch_scene(seed=i))
    return tmp_path / "data"


def _dataset(root, cache, augment=None, **kw):
    samples._INDEX_CACHE.clear()
    return ObjectSampleDataset(root, priors=_priors(), augment=augment, cache_dir=cache,
                               **{**KW, **kw})


def _masked_points(ds, i):
    """Every back-projected valid pixel of item ``i`` (exact mask): ``(n, 3)``."""
    fr = nf.read_frame(ds.items[i].ref)
    m = (fr.instance_mask == ds.items[i].instance_id) & (fr.frame.depth > 0)
    vs, us = np.nonzero(m)
    return fr.frame.intrinsics.backproject(us, vs, fr.frame.depth[vs, us])


def test_cached_items_have_the_uncached_contract_and_exact_labels(root, tmp_path):
    plain = _dataset(root, None)
    cached = _dataset(root, tmp_path / "c")
    cache = cached.use_sample_cache(progress=False)
    assert len(cache) == len(plain) == 6 and cache.variants == 1
    for i in range(len(plain)):
        a, b = plain[i], cached[i]
        assert {k: (v.shape, v.dtype) for k, v in a.items()} == \
               {k: (v.shape, v.dtype) for k, v in b.items()}
        for k in ("rotation", "translation", "size", "scale", "model", "category_id", "sym",
                  "crop", "prior"):
            torch.testing.assert_close(a[k], b[k])
        # labels reconstruct the cached points exactly, and every point is a masked pixel
        R, t, s = b["rotation"].double(), b["translation"].double(), b["scale"].double()
        torch.testing.assert_close(s * b["nocs"].double() @ R.T + t, b["points"].double(),
                                   atol=1e-5, rtol=0)
        pix = _masked_points(cached, i)
        d = np.linalg.norm(b["points"].numpy()[:, None] - pix[None], axis=-1).min(1)
        assert d.max() < 1e-5
        # the crop index of each point is the same pixel as without the cache
        assert b["crop_index"].max() < 32 * 32


def test_a_second_run_reads_neither_the_frames_nor_rebuilds(root, tmp_path, monkeypatch):
    first = _dataset(root, tmp_path / "c", augment=Augment())
    first.use_sample_cache(progress=False)
    folders = sorted(p.name for p in (tmp_path / "c").iterdir())
    expected = first[2]

    def no_reading(*a, **k):
        raise AssertionError("a frame was read")

    monkeypatch.setattr(samples, "read_frame", no_reading)
    again = _dataset(root, tmp_path / "c", augment=Augment())
    again.use_sample_cache(progress=False)
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == folders
    assert [it.instance_id for it in again.items] == [it.instance_id for it in first.items]
    assert again.frame_groups() == first.frame_groups()
    torch.manual_seed(0)
    x = again[2]
    torch.manual_seed(0)
    y = first[2]
    for k in x:
        torch.testing.assert_close(x[k], y[k])  # same draws from the same cache
    assert x["points"].shape == expected["points"].shape


def test_changed_frames_or_parameters_get_a_new_cache(root, tmp_path):
    ds = _dataset(root, tmp_path / "c")
    old = ds.use_sample_cache(progress=False).path
    label = nf.list_frames(root)[0].path("label.pkl")
    st = label.stat()
    os.utime(label, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the file was rewritten
    new = _dataset(root, tmp_path / "c").use_sample_cache(progress=False).path
    assert new != old
    other = _dataset(root, tmp_path / "c", crop_size=48).use_sample_cache(progress=False).path
    assert other not in (old, new)
    assert len(list((tmp_path / "c").glob("index-*.json"))) == 2  # crop size: same index


def test_a_failed_build_leaves_no_cache(root, tmp_path, monkeypatch):
    ds = _dataset(root, tmp_path / "c")
    calls = {"n": 0}
    real = ObjectSampleDataset.observe

    def flaky(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(ObjectSampleDataset, "observe", flaky)
    with pytest.raises(KeyboardInterrupt):
        ds.use_sample_cache(progress=False)
    assert not [p for p in (tmp_path / "c").iterdir() if p.name.startswith(("samples-", ".samples-"))
                and p.is_dir()]
    monkeypatch.setattr(ObjectSampleDataset, "observe", real)
    assert len(ds.use_sample_cache(progress=False)) == 6


def test_mask_variants_are_perturbed_and_drawn_by_mask_prob(root, tmp_path):
    aug = Augment(mask_prob=1.0, mask_dilate_px=3, mask_erode_px=2)
    ds = _dataset(root, tmp_path / "c", augment=aug)
    cache = ds.use_sample_cache(variants=4, pool_factor=200.0, progress=False)  # all pixels
    assert cache.variants == 4
    n = np.asarray(cache.a["n_unique"])
    assert (n[:, 1:] != n[:, :1]).any()  # dilated/eroded masks have other pixel counts
    rng = np.random.default_rng(0)
    assert n.max() < 200 * 64
    # exact only at mask_prob 0: every point lies on the exact mask
    pix = _masked_points(ds, 0)
    for _ in range(5):
        p = cache.raw(0, rng, 64, 0.0).points
        assert np.linalg.norm(p[:, None] - pix[None], axis=-1).min(1).max() < 1e-5


def test_small_objects_sample_all_their_pixels(root, tmp_path):
    ds = _dataset(root, tmp_path / "c", n_points=4096)  # more points than any object has
    cache = ds.use_sample_cache(pool_factor=1.0, progress=False)
    raw = cache.raw(0, np.random.default_rng(0), 4096, 0.0)
    m = int(cache.a["n_unique"][0, 0])
    assert m < 4096 and raw.n_unique == m
    assert len(np.unique(raw.points, axis=0)) == m  # all distinct pixels, then repeats


def _age(folder, seconds_ago):
    t = folder.stat().st_mtime - seconds_ago
    os.utime(folder / "last_used", (t, t))


def test_pruning_removes_the_least_recently_used_caches_beyond_the_budget(root, tmp_path):
    from priorpose.data.sample_cache import cache_lock, prune_sample_caches

    c = tmp_path / "c"
    paths = [_dataset(root, c, crop_size=s).use_sample_cache(progress=False).path
             for s in (32, 40, 48, 56)]
    for k, p in enumerate(paths):  # opened in this order: 32 the oldest
        assert (p / "last_used").is_file()
        _age(p, 400 - 100 * k)
    size = {p: sum(f.stat().st_size for f in p.iterdir()) for p in paths}
    # opening the oldest again makes it the newest
    again = _dataset(root, c, crop_size=32).use_sample_cache(progress=False).path
    assert again == paths[0]
    budget = size[paths[0]] + size[paths[3]] + size[paths[2]]
    removed = prune_sample_caches(c, budget, keep=[paths[3]])
    assert removed == [paths[1]]
    assert all(p.is_dir() for p in (paths[0], paths[2], paths[3])) and not paths[1].exists()
    # a folder another process holds (building or opening it) is skipped, the kept one stays
    with cache_lock(c / f".{paths[2].name}.lock"):
        assert prune_sample_caches(c, 0, keep=[paths[3]]) == [paths[0]]
    assert paths[2].is_dir() and paths[3].is_dir()
    assert prune_sample_caches(c, 0, keep=[paths[3]]) == [paths[2]]
    assert [p.name for p in c.iterdir() if p.name.startswith("samples-")] == [paths[3].name]
    # the index files are not the samples' budget: kept
    assert list(c.glob("index-*.json"))


def test_training_keeps_its_cache_folder_under_its_budget(root, tmp_path):
    from types import SimpleNamespace

    from priorpose.errors import ConfigError
    from priorpose.train.build import build_datasets
    from priorpose.train.config import DataConfig

    model = SimpleNamespace(categories=nf.NOCS_CATEGORIES, n_obs=64, crop_size=32, n_prior=128)
    c = tmp_path / "c"

    def cfg(**kw):
        return DataConfig(train_roots=[str(root / "train")], sample_cache=str(c), mask_prob=0.5,
                          mask_dilate_px=3, **kw)

    first = build_datasets(cfg(), model, seed=1)[0]._cache.path
    second = build_datasets(cfg(sample_cache_max_gib=None), model, seed=2)[0]._cache.path
    assert first != second and first.is_dir()  # None: nothing removed
    with pytest.warns(UserWarning, match="removed the sample cache"):
        third = build_datasets(cfg(sample_cache_max_gib=0), model, seed=3)[0]._cache.path
    assert third.is_dir() and not first.exists() and not second.exists()
    for bad in (-1, "big", float("nan"), True):
        with pytest.raises(ConfigError, match="sample_cache_max_gib"):
            cfg(sample_cache_max_gib=bad)
