"""Training configs: packaged files load, unknown keys are named, --set overrides apply."""

from __future__ import annotations

import pytest

from priorpose.errors import ConfigError, UnknownNameError
from priorpose.train import apply_overrides, list_train_configs, load_run_config


def test_all_variants_are_shipped_for_paper_and_cpu_small():
    names = set(list_train_configs())
    for size in ("paper", "cpu-small"):
        for suffix in ("", "-serial", "-noprior"):
            assert f"{size}{suffix}" in names


@pytest.mark.parametrize("name", list_train_configs())
def test_packaged_configs_resolve_to_model_configs(name):
    pytest.importorskip("priorpose.models.priorpose_net")
    from priorpose.train.build import resolve_model_config

    cfg = load_run_config(name)
    m = resolve_model_config(cfg.model)
    assert m.variant == {"serial": "serial", "noprior": "noprior"}.get(name.split("-")[-1],
                                                                        "joint")
    assert cfg.train.steps > 0 and cfg.train.checkpoint_every > 0


def test_unknown_keys_name_the_key_and_the_valid_keys():
    with pytest.raises(ConfigError, match=r"train\.lrr.*Valid:.*'lr'"):
        load_run_config("cpu-small", ["train.lrr=1"])
    with pytest.raises(ConfigError, match=r"'optim'.*Valid"):
        load_run_config("cpu-small", ["optim.lr=1"])
    with pytest.raises(UnknownNameError, match="cpu-small"):
        load_run_config("no-such-config")


def test_overrides_parse_yaml_values():
    cfg = load_run_config("configs/cpu-small.yaml",
                          ["train.lr=3e-4", "data.augment=false", "model.variant=serial",
                           "data.train_roots=[a, b]"])
    assert cfg.train.lr == 3e-4 and cfg.data.augment is False
    assert cfg.model["variant"] == "serial" and cfg.data.train_roots == ["a", "b"]
    assert apply_overrides({}, ["a.b.c=1"]) == {"a": {"b": {"c": 1}}}
    with pytest.raises(ConfigError, match="key.sub=value"):
        apply_overrides({}, ["nonsense"])


def test_config_dataclasses_are_read_by_one_helper():
    """Data, train, loss and classifier configs: unknown keys name the key and list the valid
    ones in field order; scalars are checked against the field's type."""
    import dataclasses

    from priorpose.checks import dataclass_from_dict
    from priorpose.classify.model import ClassifierConfig
    from priorpose.losses import LossConfig
    from priorpose.train.config import DataConfig, TrainConfig

    for cls, where in ((DataConfig, "data"), (TrainConfig, "train"), (LossConfig, "loss"),
                       (ClassifierConfig, "classifier config")):
        valid = [f.name for f in dataclasses.fields(cls)]
        with pytest.raises(ConfigError) as e:
            (cls.from_dict({"nope": 1}) if hasattr(cls, "from_dict")
             else dataclass_from_dict(cls, {"nope": 1}, prefix=where))
        assert "nope" in str(e.value) and f"Valid: {valid}" in str(e.value)
    assert dataclass_from_dict(TrainConfig, {"lr": "3e-4", "steps": 5.0}).lr == 3e-4
    with pytest.raises(ConfigError, match="train.augment|data.augment"):
        dataclass_from_dict(DataConfig, {"augment": "yes"}, prefix="data")
    assert ClassifierConfig.from_dict({"point_widths": [8, 16]}).point_widths == (8, 16)
    with pytest.raises(ConfigError, match="must be a mapping"):
        dataclass_from_dict(LossConfig, ["w_nocs"], prefix="loss")


def test_exponent_floats_are_numbers_in_every_config_reader(tmp_path):
    """YAML 1.1 reads ``3e-4`` (no dot) as a string; a tracker or estimator field checked as
    a number then refused ``--set agree_deg=1e1``. Every reader takes it as a float."""
    from priorpose.cli.bench_cmd import _tracker_overrides
    from priorpose.cli.eval_cmd import parse_overrides
    from priorpose.estimator import load_config
    from priorpose.tracking import TrackerConfig

    assert apply_overrides({}, ["train.lr=3e-4"]) == {"train": {"lr": 3e-4}}
    assert TrackerConfig.from_dict(_tracker_overrides(["agree_deg=1e1"])).agree_deg == 10.0
    assert parse_overrides(["refine.score_distance=4e-2"]) == {"refine.score_distance": 0.04}
    path = tmp_path / "est.yaml"
    path.write_text("model: priorpose.cpu-small-v9\nrefine: {name: align, score_distance: 4e-2}\n")
    cfg = load_config(str(path))
    assert cfg.refine.params["score_distance"] == 0.04
    # what is not a number stays text, ints stay ints
    assert apply_overrides({}, ["a=1e", "b=10", "c=e5"]) == {"a": "1e", "b": 10, "c": "e5"}
