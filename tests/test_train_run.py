"""run_training end to end on a tiny dataset: fine-tuning from given weights."""

from __future__ import annotations

import pytest
import torch
from test_data_helpers import patch_scene

from priorpose.data import nocs_format as nf
from priorpose.errors import CheckpointError
from priorpose.train import load_checkpoint
from priorpose.train.config import load_run_config
from priorpose.train.run import run_training


@pytest.fixture()
def data_root(tmp_path):
    for i in range(2):
        nf.write_frame(tmp_path / "data", f"00000/{i:04d}", patch_scene(seed=i))
    return tmp_path / "data"


def _cfg(root, *extra):
    return load_run_config("cpu-small", [
        f"data.train_roots=[{root}]", "data.val_roots=[]", "data.n_points=64",
        "data.crop_size=32", "data.num_workers=0", "train.steps=1", "train.batch_size=2",
        "train.progress=false", "train.warmup_steps=0", *extra])


def test_init_from_starts_from_the_given_weights(data_root, tmp_path):
    torch.set_num_threads(1)
    run_training(_cfg(data_root), tmp_path / "a")
    a, _ = load_checkpoint(tmp_path / "a")
    # lr 0: the fine-tuned run's weights stay exactly the ones it started from
    run_training(_cfg(data_root, f"train.init_from={tmp_path / 'a'}", "train.lr=0.0",
                      "train.seed=5"), tmp_path / "b")
    b, cfg = load_checkpoint(tmp_path / "b")
    assert cfg["train"]["init_from"] == str(tmp_path / "a")
    assert all(torch.equal(a[k], b[k]) for k in a)
    # without init_from the seed-5 initialisation differs
    run_training(_cfg(data_root, "train.lr=0.0", "train.seed=5"), tmp_path / "c")
    c, _ = load_checkpoint(tmp_path / "c")
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_init_from_another_architecture_names_the_mismatch(data_root, tmp_path):
    run_training(_cfg(data_root, "model.variant=noprior"), tmp_path / "np")
    with pytest.raises(CheckpointError, match="init_from"):
        run_training(_cfg(data_root, f"train.init_from={tmp_path / 'np'}"), tmp_path / "j")
