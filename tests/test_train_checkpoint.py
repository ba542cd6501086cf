"""Checkpoints: round trip, SHA-256 verification, architecture mismatch, inference export."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from priorpose.errors import CheckpointError
from priorpose.train import (
    export_inference,
    find_last_checkpoint,
    load_checkpoint,
    load_state_dict_into,
    save_training_checkpoint,
    save_weights,
)


def _net(width=8):
    torch.manual_seed(1)
    return nn.Sequential(nn.Linear(3, width), nn.BatchNorm1d(width), nn.ReLU(),
                         nn.Linear(width, 2))


def test_weights_round_trip_gives_identical_outputs(tmp_path):
    net = _net().eval()
    x = torch.randn(5, 3)
    path = save_weights(tmp_path / "w.safetensors", net.state_dict(), {"model": {"width": 8}})
    state, cfg = load_checkpoint(path)
    assert cfg["model"] == {"width": 8}
    other = _net()
    torch.nn.init.zeros_(other[0].weight)
    load_state_dict_into(other, state)
    assert torch.equal(other.eval()(x), net(x))


def test_priorpose_net_round_trip_gives_identical_outputs(tmp_path):
    pytest.importorskip("priorpose.models.priorpose_net")
    from priorpose.models.priorpose_net import ModelConfig, PriorPoseNet, get_preset

    cfg = get_preset("cpu-small").replace(d_model=32, n_blocks=1, n_obs=64, n_prior=32,
                                          crop_size=32, pn2_npoints=(32, 16),
                                          n_obs_seeds=16, n_prior_seeds=8, knn_k=4)
    torch.manual_seed(0)
    net = PriorPoseNet(cfg).eval()
    B, N, S = 2, 64, 32
    from priorpose.models.io import NetInputs

    batch = NetInputs(points=torch.randn(B, N, 3) * 0.05 + torch.tensor([0, 0, 0.6]),
                      crop=torch.rand(B, 3, S, S), crop_index=torch.randint(0, S * S, (B, N)),
                      prior=torch.randn(B, cfg.n_prior, 3) * 0.2,
                      category_id=torch.tensor([0, 5]))
    save_weights(tmp_path / "m.safetensors", net.state_dict(), {"model": cfg.to_dict()})
    state, stored = load_checkpoint(tmp_path / "m.safetensors")
    torch.manual_seed(99)
    again = PriorPoseNet(ModelConfig.from_dict(stored["model"])).eval()
    load_state_dict_into(again, state)
    with torch.no_grad():
        a, b = net(batch), again(batch)
    for k in ("nocs", "rotation", "translation", "size", "model"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k


def test_sha_mismatch_names_the_file(tmp_path):
    path = save_weights(tmp_path / "w.safetensors", _net().state_dict(), {})
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"w\.safetensors.*corrupt"):
        load_checkpoint(path)
    (tmp_path / "w.safetensors.sha256").unlink()
    with pytest.raises(CheckpointError, match="sidecar"):
        load_checkpoint(path)


def test_architecture_mismatch_lists_keys_and_shapes(tmp_path):
    path = save_weights(tmp_path / "w.safetensors", _net(8).state_dict(), {})
    state, _ = load_checkpoint(path)
    with pytest.raises(CheckpointError) as e:
        load_state_dict_into(_net(16), state)
    msg = str(e.value)
    assert "0.weight: checkpoint (8, 3) vs model (16, 3)" in msg
    with pytest.raises(CheckpointError, match=r"missing keys \[4\.bias"):
        load_state_dict_into(nn.Sequential(*_net(8), nn.Linear(2, 2)), state)


def test_run_folder_checkpoints_are_atomic_pruned_and_found(tmp_path):
    net = _net()
    for step in (3, 6, 9, 12):
        save_training_checkpoint(tmp_path, step, net.state_dict(), {"train": {"steps": 12}},
                                 {"optimizer": {}}, keep_last=2, keep_every=6)
    names = sorted(p.name for p in (tmp_path / "checkpoints").glob("step_*"))
    assert names == ["step_000006", "step_000009", "step_000012"]
    assert find_last_checkpoint(tmp_path).name == "step_000012"
    # a half-written folder of a killed save and a broken last.json are ignored
    (tmp_path / "checkpoints" / ".step_000015.abc").mkdir()
    (tmp_path / "checkpoints" / "last.json").write_text("{not json")
    assert find_last_checkpoint(tmp_path).name == "step_000012"
    _, cfg = load_checkpoint(tmp_path)
    assert cfg["_step"] == 12


def test_export_inference_is_small_fp16_and_loads(tmp_path):
    net = _net().eval()
    save_training_checkpoint(tmp_path / "run", 5, net.state_dict(),
                             {"model": {"w": 8}, "train": {"steps": 5}}, {"optimizer": {}})
    out = export_inference(tmp_path / "run", tmp_path / "model.safetensors", fp16=True)
    state, cfg = load_checkpoint(out)
    assert state["0.weight"].dtype == torch.float16
    assert cfg["trained_steps"] == 5 and "train" not in cfg
    other = _net(8)
    load_state_dict_into(other, state)
    assert other[0].weight.dtype == torch.float32
    assert torch.allclose(other[0].weight, net[0].weight, atol=1e-3)
    assert json.loads(json.dumps(cfg))  # plain JSON
    with pytest.raises(CheckpointError, match="MiB"):
        export_inference(tmp_path / "run", tmp_path / "big.safetensors", max_mib=1e-6)
