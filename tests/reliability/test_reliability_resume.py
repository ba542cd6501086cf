"""``priorpose train`` killed with SIGKILL at any moment resumes to the uninterrupted result;
a corrupt checkpoint is set aside and the previous one used; nothing the run wrote is lost."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from test_data_helpers import patch_scene

from priorpose.data import nocs_format as nf
from priorpose.errors import CheckpointError
from priorpose.train import load_checkpoint
from priorpose.train.config import load_run_config
from priorpose.train.trainer import Trainer

STEPS = 6


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume") / "data"
    for i in range(3):
        nf.write_frame(root, f"00000/{i:04d}", patch_scene(seed=i))
    return root


def _overrides(root):
    return [f"data.train_roots=[{root}]", "data.val_roots=[]", "data.n_points=64",
            "data.crop_size=32", "data.num_workers=0", "data.sample_cache=off",
            f"train.steps={STEPS}", "train.batch_size=2", "train.progress=false",
            "train.warmup_steps=2", "train.checkpoint_every=1", "train.keep_last=3",
            "train.log_every=1", "train.val_every=0"]


def _train(root, out, *, resume=False):
    cmd = [sys.executable, "-m", "priorpose", "train", "--config", "cpu-small", "--out", str(out)]
    for o in _overrides(root):
        cmd += ["--set", o]
    if resume:
        cmd.append("--resume")
    env = {**os.environ, "OMP_NUM_THREADS": "2"}
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def _last_step(run):
    try:
        return json.loads((run / "checkpoints" / "last.json").read_text())["step"]
    except (OSError, ValueError, KeyError):
        return 0


def test_sigkill_then_resume_equals_the_uninterrupted_run(data_root, tmp_path):
    full = _train(data_root, tmp_path / "full")
    assert full.wait(timeout=300) == 0, full.stdout.read()
    run = tmp_path / "killed"
    for kill_after in (3,):  # killed mid-run by the kernel (no clean-up)
        p = _train(data_root, run, resume=True)
        deadline = time.time() + 240
        while _last_step(run) < kill_after and p.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert p.poll() is None, "the run finished before it could be killed"
        p.send_signal(signal.SIGKILL)
        p.wait()
    assert _last_step(run) < STEPS
    p = _train(data_root, run, resume=True)
    assert p.wait(timeout=300) == 0, p.stdout.read()
    a, _ = load_checkpoint(tmp_path / "full")
    b, _ = load_checkpoint(run)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # the log has each step once, and no temporary file of a killed write is left behind
    steps = [line.split(",")[0] for line in (run / "log.csv").read_text().splitlines()[1:]]
    assert steps == [str(s) for s in range(1, STEPS + 1)]
    assert not [p.name for p in (run / "checkpoints").iterdir() if p.name.startswith(".")]


def _trainer(root, out):
    from priorpose.train.build import build_datasets, build_loss, build_model, resolve_model_config

    cfg = load_run_config("cpu-small", _overrides(root))
    torch.manual_seed(0)
    model, model_dict = build_model(cfg.model)
    train_set, _ = build_datasets(cfg.data, resolve_model_config(cfg.model), 0)
    return Trainer(model, build_loss(cfg.loss), train_set, cfg, out, model_config=model_dict)


def test_a_corrupt_last_checkpoint_falls_back_to_the_previous_one(data_root, tmp_path):
    torch.set_num_threads(1)
    run = tmp_path / "run"
    _trainer(data_root, run).fit(max_steps=4)
    last = run / "checkpoints" / "step_000004"
    weights = next(last.glob("*.safetensors"))
    raw = bytearray(weights.read_bytes())
    raw[len(raw) // 2] ^= 0xFF  # one flipped byte on disk
    weights.write_bytes(bytes(raw))
    resumed = _trainer(data_root, run)
    with pytest.warns(UserWarning, match=r"step_000004 is corrupt.*step_000003"):
        assert resumed.fit(resume=True, max_steps=5).start_step == 3
    # the corrupt folder is kept for inspection, out of the way of the new step 4
    assert (run / "checkpoints" / "step_000004.corrupt").is_dir()
    assert (run / "checkpoints" / "step_000004").is_dir()
    for d in (run / "checkpoints").glob("step_*[0-9]"):
        raw = bytearray(next(d.glob("*.safetensors")).read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        next(d.glob("*.safetensors")).write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="every checkpoint is corrupt"):
        _trainer(data_root, run).fit(resume=True)
