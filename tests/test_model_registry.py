"""Named models (``family.tag`` records), the observation contract, one image-encoder registry."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest
import torch
from safetensors import safe_open
from test_data_helpers import patch_scene
from torch import nn

from priorpose.backends.base import Backend
from priorpose.core import Detection, ObjectPose
from priorpose.errors import ConfigError, UnknownNameError
from priorpose.estimator import PoseEstimator
from priorpose.estimator.config import load_config
from priorpose.models import ImageEncoder
from priorpose.models.registry import (
    ARCHITECTURES,
    DEFAULT_MODEL,
    FAMILIES,
    check_model_name,
    get_model,
    list_models,
    resolve_network_config,
)
from priorpose.observation import ObservationSpec
from priorpose.plugin import build_components, hookimpl
from priorpose.plugin import manager as manager_mod


@pytest.mark.parametrize("name", list_models())
def test_every_record_is_consistent(name):
    m = get_model(name)
    assert f"{m.family}.{m.tag}" == name and m.family in FAMILIES
    assert m.network.variant == FAMILIES[m.family]
    assert m.observation == ObservationSpec(m.network.n_obs, m.network.crop_size,
                                            m.outlier_factor)
    assert m.image_encoder == (m.network.image_encoder, m.network.image_encoder_params)
    # the factory gives the record's network back, under its name
    assert resolve_network_config(name) == (m.network, name)


def test_shipped_record_describes_the_shipped_file():
    m = get_model(DEFAULT_MODEL)
    assert m.weights.status() == "ok" and m.classifier.status() == "ok"
    with safe_open(str(m.weights.path), "pt") as f:
        header = json.loads(f.metadata()["config"])
    # the file's own config is the record's network: the record cannot drift from the weights
    assert resolve_network_config(header["model"])[0] == m.network
    assert m.observation == ObservationSpec(512, 96, None)
    assert m.network == ARCHITECTURES["cpu-small"]


def test_unknown_names_list_the_models():
    with pytest.raises(UnknownNameError, match=r"model 'priorpose.tiny' does not exist.*"
                                               r"priorpose.cpu-small-v4"):
        get_model("priorpose.tiny")
    with pytest.raises(UnknownNameError, match="model preset 'tiny'"):
        resolve_network_config({"preset": "tiny"})
    with pytest.raises(ConfigError, match="not both"):
        resolve_network_config({"name": "priorpose.paper", "preset": "paper"})
    with pytest.raises(ConfigError, match="d_modl"):
        resolve_network_config({"name": "priorpose.paper", "d_modl": 3})


def test_old_preset_sections_resolve_to_the_named_records():
    cfg, name = resolve_network_config({"preset": "cpu-small", "variant": "serial"})
    assert (cfg, name) == (get_model("priorpose-serial.cpu-small").network,
                           "priorpose-serial.cpu-small")
    cfg, name = resolve_network_config({"name": "priorpose.cpu-small", "variant": "noprior",
                                        "d_model": 48})
    assert name == "priorpose-noprior.cpu-small" and (cfg.variant, cfg.d_model) == ("noprior", 48)
    assert check_model_name("priorpose.cpu-small-v5", {"model": cfg.to_dict() | {
        "variant": "joint"}}) == "priorpose.cpu-small-v5"
    with pytest.raises(ConfigError, match="priorpose-noprior.TAG"):
        check_model_name("priorpose.cpu-small-v5", {"model": cfg.to_dict()})


def test_estimator_configs_name_a_model():
    cfg = load_config({"model": DEFAULT_MODEL})
    assert cfg.backend.name == "priorpose" and cfg.model == DEFAULT_MODEL
    # a model name alone is a config; parameters of its backend may still be given
    assert load_config(DEFAULT_MODEL).model == DEFAULT_MODEL
    assert load_config({"model": DEFAULT_MODEL, "backend": {"name": "priorpose",
                                                            "batch_size": 4}}).backend.params == {
        "batch_size": 4}
    with pytest.raises(ConfigError, match="runs on backend 'priorpose', not 'geometric'"):
        load_config({"model": DEFAULT_MODEL, "backend": "geometric"})
    with pytest.raises(UnknownNameError, match="model 'priorpose.v9'"):
        load_config({"model": "priorpose.v9"})
    # the shipped presets name the model instead of a file
    for preset in ("default", "priorpose", "priorpose-align", "priorpose-icp"):
        assert load_config(preset).model == DEFAULT_MODEL


def test_the_estimator_reads_the_backends_observation_spec():
    est = PoseEstimator.from_config("priorpose", segmenter=None, classifier=None)
    assert est.observation == est.backend.observation_spec == get_model(DEFAULT_MODEL).observation
    assert (est.n_points, est.crop_size) == (512, 96)  # not the config's 1024 / 224
    info = est.describe()["model"]
    assert info["model"] == DEFAULT_MODEL and info["sha256"] == get_model(DEFAULT_MODEL).weights.sha256
    # the config's outlier removal replaces the spec's; sizes stay the network's
    est = PoseEstimator.from_config("priorpose", segmenter=None, classifier=None,
                                    outlier_factor=2.5, n_points=128)
    assert est.observation == ObservationSpec(512, 96, 2.5)


class _SpecBackend(Backend):
    name = "spec-backend"

    def __init__(self, spec):
        self.spec = spec
        self.seen: list[int] = []

    @property
    def observation_spec(self):
        return self.spec

    def estimate(self, batch):
        self.seen.extend(o.points.shape[0] for o in batch.observations)
        return [ObjectPose(c, np.eye(3), np.array([0, 0, 0.5]), np.full(3, 0.1))
                for c in batch.categories]


def _masks(scene):
    """The ``(H, W)`` bool masks of a :func:`patch_scene`'s two objects."""
    return [scene.instance_mask == o.instance_id for o in scene.objects if not o.is_distractor]


def _plugin(**hooks):
    mod = types.ModuleType("test_registry_plugin")
    for k, v in hooks.items():
        setattr(mod, k, hookimpl(v))
    return mod


def test_a_backend_spec_decides_what_it_is_fed():
    backend = _SpecBackend(ObservationSpec(40, 24))

    def priorpose_register_backends(registry):
        registry.register("spec-backend", lambda context: backend)

    comps = build_components(disabled=set(), load_entrypoints=False, extra_plugins={
        "specplug": _plugin(priorpose_register_backends=priorpose_register_backends)})
    est = PoseEstimator.from_config({"backend": "spec-backend", "segmenter": None},
                                    components=comps)
    assert est.observation == ObservationSpec(40, 24)
    nf_frame = patch_scene(seed=1)
    masks = _masks(nf_frame)
    poses = est.predict(nf_frame.frame, [Detection(m, category="mug") for m in masks])
    assert all(p.ok for p in poses) and backend.seen == [40] * len(masks)
    assert est.observe(nf_frame.frame, Detection(masks[0], "mug")).crop.shape == (24, 24, 3)
    # a backend without a spec gets the config's
    backend.spec = None
    est = PoseEstimator.from_config({"backend": "spec-backend", "segmenter": None,
                                     "n_points": 33, "crop_size": 16}, components=comps)
    assert est.observation == ObservationSpec(33, 16)


def test_models_command_lists_the_records(capsys):
    from priorpose.cli import main

    assert main(["models", "priorpose.cpu-small*"]) == 0
    out = capsys.readouterr().out
    assert "priorpose.cpu-small-v5" in out and "priorpose-cpu-small-v5.safetensors (ok)" in out
    assert "priorpose.cpu-small-v4" in out and "priorpose-cpu-small.safetensors (ok)" in out
    assert "512 pts, 96 px" in out and "priorpose.paper" not in out
    assert main(["models", "--show", DEFAULT_MODEL]) == 0
    out = capsys.readouterr().out
    assert "classifier.safetensors (ok)" in out and get_model(DEFAULT_MODEL).weights.sha256 in out
    assert main(["models", "--show", "priorpose.nope"]) == 1
    assert "does not exist" in capsys.readouterr().err


class TinyEncoder(ImageEncoder):
    """A plugin's encoder: one strided conv, ``(B, 3, S, S) -> (B, 4, S/8, S/8)``."""

    def __init__(self, channels: int = 4):
        super().__init__()
        self.conv = nn.Conv2d(3, channels, 8, stride=8)
        self.out_channels = channels

    def forward(self, crop):
        return self.conv(crop)


@pytest.fixture()
def tiny_encoder_plugin(monkeypatch):
    """The process-wide registries with a plugin that registers ``tiny-test``."""
    def priorpose_register_image_encoders(registry):
        registry.register("tiny-test", lambda context, channels=4: TinyEncoder(channels),
                          description="test encoder")

    comps = build_components(disabled=set(), load_entrypoints=False, extra_plugins={
        "tinyenc": _plugin(priorpose_register_image_encoders=priorpose_register_image_encoders)})
    monkeypatch.setattr(manager_mod, "_components", comps)
    return comps


def test_a_plugin_image_encoder_trains_and_runs(tiny_encoder_plugin, tmp_path):
    from priorpose.data import nocs_format as nf
    from priorpose.train import load_checkpoint
    from priorpose.train.config import load_run_config
    from priorpose.train.run import run_training

    torch.set_num_threads(1)
    for i in range(2):
        nf.write_frame(tmp_path / "data", f"00000/{i:04d}", patch_scene(seed=i))
    cfg = load_run_config("cpu-small", [
        f"data.train_roots=[{tmp_path / 'data'}]", "data.val_roots=[]", "data.num_workers=0",
        "model.image_encoder=tiny-test", "model.image_encoder_params={channels: 3}",
        "model.n_obs=64", "model.crop_size=32", "model.pn2_npoints=[32, 16]",
        "train.steps=2", "train.batch_size=2", "train.progress=false",
        "train.warmup_steps=0", "train.checkpoint_every=2"])
    result = run_training(cfg, tmp_path / "run")
    state, config = load_checkpoint(tmp_path / "run")
    assert config["_step"] == 2 and config["_model"] == "priorpose.cpu-small"
    assert state["obs_tokens.image.conv.weight"].shape == (3, 3, 8, 8)  # the plugin's weights
    assert result is not None

    est = PoseEstimator.from_config({"backend": "priorpose", "segmenter": None,
                                     "checkpoint": str(tmp_path / "run")})
    assert isinstance(est.backend.net.obs_tokens.image, TinyEncoder)
    assert est.observation == ObservationSpec(64, 32)
    frame = patch_scene(seed=0)
    poses = est.predict(frame.frame, [Detection(m, "mug") for m in _masks(frame)])
    assert len(poses) == 2 and all(p.ok for p in poses)
    assert est.describe()["model"]["model"] == "priorpose.cpu-small"
    # a release keeps the weights and takes its own name
    from priorpose.train.checkpoint import checkpoint_info, export_inference

    out = export_inference(tmp_path / "run", tmp_path / "rel.safetensors", name="priorpose.tiny-v1")
    assert checkpoint_info(out)["model"] == "priorpose.tiny-v1"
    assert checkpoint_info(export_inference(tmp_path / "run", tmp_path / "same.safetensors")
                           )["model"] == "priorpose.cpu-small"
    with pytest.raises(ConfigError, match="priorpose.TAG"):
        export_inference(tmp_path / "run", tmp_path / "bad.safetensors", name="priorpose-serial.x")
