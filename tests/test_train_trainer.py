"""The training loop: schedule, seeded sharding, exact resume, DDP replicas agreeing."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torch import nn
from torch.utils.data import Dataset

from priorpose.errors import ConfigError
from priorpose.train import RunConfig, Trainer, find_last_checkpoint, load_checkpoint
from priorpose.train.distributed import DistInfo, SeededShardSampler
from priorpose.train.trainer import lr_factor


class ToyNet(nn.Module):
    """A small regressor with dropout, so per-step RNG handling matters."""

    def __init__(self, width: int = 16):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(3, width), nn.ReLU(), nn.Dropout(0.2),
                                 nn.Linear(width, 1))

    def forward(self, batch):
        return {"y": self.net(batch["x"]).squeeze(-1)}


def toy_split(batch):
    """The toy model reads ``x`` and the loss ``y`` from the same batch dict."""
    return batch, batch


def toy_loss(outputs, batch):
    mse = ((outputs["y"] - batch["y"]) ** 2).mean()
    return {"total": mse, "mse": mse}


class ToyData(Dataset):
    """Items with augmentation drawn from numpy's *global* RNG (the hardest case to resume)."""

    def __init__(self, n: int = 20):
        g = np.random.default_rng(0)
        self.x = g.normal(size=(n, 3)).astype(np.float32)
        self.y = (self.x @ np.array([1.0, -2.0, 0.5], dtype=np.float32)).astype(np.float32)

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        noise = np.random.normal(scale=0.01, size=3).astype(np.float32)  # noqa: NPY002
        return {"x": torch.from_numpy(self.x[i] + noise), "y": torch.tensor(self.y[i])}


def _config(steps=6, every=3, **train):
    return RunConfig.from_dict({
        "name": "toy",
        "model": {"preset": "toy"},
        "train": {"steps": steps, "batch_size": 4, "lr": 1e-2, "warmup_steps": 2,
                  "checkpoint_every": every, "log_every": 1, "progress": False,
                  "amp": "off", "seed": 3, **train},
    })


def _trainer(run_dir, cfg, loss=toy_loss, dist_info=None):
    torch.manual_seed(0)
    return Trainer(ToyNet(), loss, ToyData(), cfg, run_dir, dist_info=dist_info, split=toy_split)


def test_lr_schedule_warms_up_then_decays_to_the_floor():
    f = [lr_factor(s, 100, 10, 0.1) for s in range(101)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(f[10:], f[11:]))
    assert f[100] == pytest.approx(0.1)


def test_sampler_is_a_function_of_seed_and_epoch_and_shards_disjointly():
    s0, s1 = SeededShardSampler(10, 2, 5, 0, 2), SeededShardSampler(10, 2, 5, 1, 2)
    assert s0.batches(3) == SeededShardSampler(10, 2, 5, 0, 2).batches(3)
    assert s0.batches(3) != s0.batches(4)
    seen = sum(s0.batches(0), []) + sum(s1.batches(0), [])
    assert len(seen) == 8 and len(set(seen)) == 8
    assert not set(sum(s0.batches(0), [])) & set(sum(s1.batches(0), []))


def test_grouped_sampler_keeps_each_group_together_and_covers_every_item():
    groups = [0, 0, 0, 1, 1, 2, 3, 3, 3, 4, 5, 5]  # e.g. the frame of each object
    s = SeededShardSampler(12, 4, 7, groups=groups)
    assert s.batches(0) == SeededShardSampler(12, 4, 7, groups=groups).batches(0)
    order = sum(s.batches(0), [])
    assert sorted(order) == list(range(12))
    # the group ids along the epoch change only at group boundaries (each group contiguous)
    seq = [groups[i] for i in order]
    runs = [g for k, g in enumerate(seq) if k == 0 or g != seq[k - 1]]
    assert sorted(runs) == sorted(set(groups))
    assert s.batches(0) != s.batches(1)
    # two ranks get disjoint contiguous shares of the same epoch order
    r0 = sum(SeededShardSampler(12, 3, 7, 0, 2, groups=groups).batches(0), [])
    r1 = sum(SeededShardSampler(12, 3, 7, 1, 2, groups=groups).batches(0), [])
    assert not set(r0) & set(r1) and len(r0) == len(r1) == 6
    with pytest.raises(ValueError, match="groups has 3 entries"):
        SeededShardSampler(12, 4, 7, groups=[0, 1, 2])


def test_stratified_sampler_mixes_the_roots_in_the_given_shares():
    """SPD's 3:1 CAMERA:REAL mix: 40 CAMERA objects, 8 REAL ones, shares [3, 1]: each epoch of
    48 items holds 36 CAMERA objects, none twice, and each REAL object 1 or 2 times (12)."""
    strata = [0] * 40 + [1] * 8
    s = SeededShardSampler(48, 4, 3, strata=strata, shares=[3, 1])
    for epoch in range(3):
        order = sum(s.batches(epoch), [])
        assert len(order) == 48
        cam = [i for i in order if i < 40]
        real = [i for i in order if i >= 40]
        assert len(cam) == 36 and len(set(cam)) == 36
        counts = np.bincount(real, minlength=48)[40:]
        assert len(real) == 12 and set(counts.tolist()) <= {1, 2}
    assert s.batches(1) == SeededShardSampler(48, 4, 3, strata=strata, shares=[3, 1]).batches(1)
    assert s.batches(0) != s.batches(1)
    # the epochs differ in which CAMERA objects they skip: all are seen over a few epochs
    seen = set(sum((sum(s.batches(e), []) for e in range(6)), []))
    assert seen == set(range(48))
    # two ranks: disjoint shares of one epoch (a REAL object may repeat across them)
    r0 = sum(SeededShardSampler(48, 4, 3, 0, 2, strata=strata, shares=[3, 1]).batches(0), [])
    r1 = sum(SeededShardSampler(48, 4, 3, 1, 2, strata=strata, shares=[3, 1]).batches(0), [])
    assert sorted(r0 + r1) == sorted(sum(s.batches(0), []))
    with pytest.raises(ValueError, match="no items"):
        SeededShardSampler(4, 2, 0, strata=[0, 0, 0, 0], shares=[1, 1])
    with pytest.raises(ValueError, match="groups"):
        SeededShardSampler(4, 2, 0, groups=[0, 0, 1, 1], strata=[0, 0, 1, 1], shares=[1, 1])


def test_root_weights_are_checked_against_the_train_roots():
    from priorpose.train.config import DataConfig

    assert DataConfig(train_roots=["a", "b"], root_weights=[3, 1]).root_weights == [3.0, 1.0]
    for bad in ([3], [3, 0], [3, "x"], [3, float("nan")]):
        with pytest.raises(ConfigError, match="one positive number per train root"):
            DataConfig(train_roots=["a", "b"], root_weights=bad)
    with pytest.raises(ConfigError, match="group_by_frame"):
        DataConfig(train_roots=["a", "b"], root_weights=[1, 1], group_by_frame=True)


def test_group_by_frame_needs_a_dataset_that_names_its_frames(tmp_path):
    cfg = RunConfig.from_dict({**_config().to_dict(), "data": {"group_by_frame": True}})
    with pytest.raises(ConfigError, match="frame_groups"):
        _trainer(tmp_path / "run", cfg)


def test_a_run_made_before_a_config_key_existed_still_resumes(tmp_path):
    tr = _trainer(tmp_path / "run", _config())
    stored = tr.config_dict
    old = {**stored, "data": {k: v for k, v in stored["data"].items() if k != "group_by_frame"}}
    tr._check_resumable(old)  # the missing key reads as its default: no error
    changed = {**stored, "data": {**stored["data"], "group_by_frame": True}}
    with pytest.raises(ConfigError, match="data.group_by_frame"):
        tr._check_resumable(changed)


def test_resume_gives_the_same_weights_as_an_uninterrupted_run(tmp_path):
    full = _trainer(tmp_path / "full", _config())
    res = full.fit()
    assert res.step == 6

    part = _trainer(tmp_path / "part", _config())
    assert part.fit(max_steps=3).step == 3
    resumed = _trainer(tmp_path / "part", _config())
    res2 = resumed.fit(resume=True)
    assert res2.start_step == 3 and res2.step == 6
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the optimizer went somewhere: weights differ from the initialisation
    torch.manual_seed(0)
    init = ToyNet().state_dict()
    assert not all(torch.equal(a[k], init[k]) for k in a)
    # the CSV log of the resumed run has each step once
    steps = [int(line.split(",")[0]) for line in
             (tmp_path / "part" / "log.csv").read_text().splitlines()[1:]]
    assert steps == list(range(1, 7))


def test_a_killed_run_resumes_from_its_last_checkpoint(tmp_path):
    calls = {"n": 0}

    def dying_loss(outputs, batch):
        calls["n"] += 1
        if calls["n"] == 5:  # killed during step 5: steps 4 is lost, checkpoint 3 survives
            raise KeyboardInterrupt
        return toy_loss(outputs, batch)

    with pytest.raises(KeyboardInterrupt):
        _trainer(tmp_path / "run", _config(), loss=dying_loss).fit()
    assert find_last_checkpoint(tmp_path / "run").name == "step_000003"
    resumed = _trainer(tmp_path / "run", _config())
    assert resumed.fit(resume=True).start_step == 3
    full = _trainer(tmp_path / "full", _config())
    full.fit()
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_refuses_a_changed_config_and_fresh_start_refuses_an_existing_run(tmp_path):
    _trainer(tmp_path / "run", _config()).fit(max_steps=3)
    with pytest.raises(ConfigError, match="train.lr"):
        _trainer(tmp_path / "run", _config(lr=0.5)).fit(resume=True)
    with pytest.raises(ConfigError, match="--resume"):
        _trainer(tmp_path / "run", _config()).fit()
    # checkpoint config holds the whole run config
    _, cfg = load_checkpoint(tmp_path / "run")
    assert cfg["train"]["steps"] == 6 and cfg["_step"] == 3


def _ddp_worker(rank: int, world: int, init_file: str, run_dir: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank,
                            world_size=world)
    try:
        torch.manual_seed(rank)  # different initialisations: DDP must broadcast rank 0's
        tr = Trainer(ToyNet(), toy_loss, ToyData(), _config(steps=4, every=2), run_dir,
                     dist_info=DistInfo(rank, world, rank, True), split=toy_split)
        tr.fit()
        torch.save(tr.model.state_dict(), f"{out_dir}/rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def test_ddp_two_gloo_processes_keep_identical_replicas(tmp_path):
    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "init"), str(tmp_path / "run"),
                                str(tmp_path)), nprocs=2, join=True)
    a = torch.load(tmp_path / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    torch.manual_seed(0)
    assert not torch.equal(a["net.0.weight"], ToyNet().state_dict()["net.0.weight"])
    # rank 0 alone wrote the checkpoints; they hold the replicas' weights
    state, _ = load_checkpoint(tmp_path / "run")
    assert all(torch.equal(state[k], a[k]) for k in a)
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").glob("step_*")) == [
        "step_000002", "step_000004"]


def test_the_training_log_has_the_losses_and_keeps_its_rows_when_resumed(tmp_path):
    import csv

    cfg = _config(every=2)
    run = tmp_path / "run"
    _trainer(run, cfg).fit(max_steps=2)
    with open(run / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and "total" in rows[0] and "grad_norm" in rows[0]
    assert all(float(r["total"]) > 0 for r in rows)
    _trainer(run, cfg).fit(resume=True, max_steps=4)
    with open(run / "log.csv") as f:
        again = list(csv.DictReader(f))
    assert [r["step"] for r in again[:len(rows)]] == [r["step"] for r in rows]
    assert int(again[-1]["step"]) == 4 and "total" in again[-1]
