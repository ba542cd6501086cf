"""``priorpose recipe`` end to end at tiny sizes on the CPU (the GPU recipe's code path)."""

import json

from priorpose.cli import main
from priorpose.train.checkpoint import load_checkpoint

TINY = ["model.d_model=32", "model.n_blocks=1", "model.n_heads=2", "model.n_obs_seeds=16",
        "model.n_prior_seeds=16", "model.knn_k=8", "model.pose_hidden=32",
        "train.batch_size=2", "train.log_every=1"]


def test_recipe_renders_trains_within_budget_and_evaluates(tmp_path, capsys):
    out = tmp_path / "recipe"
    args = ["recipe", "--out", str(out), "--minutes", "0.4", "--config", "cpu-small",
            "--device", "cpu", "--train-frames", "3", "--val-frames", "2", "--workers", "1",
            "--probe-steps", "4", "--quiet"]
    for kv in TINY:
        args += ["--set", kv]
    assert main(args) == 0
    info = json.loads((out / "recipe.json").read_text())
    # the schedule was sized from the probe to the budget, and training kept to it
    assert info["steps"] >= 1 and 1 <= info["trained_steps"] <= info["steps"]
    assert info["train_s"] < 0.4 * 60 * 1.5 + 10
    assert not (out / "probe").exists()
    weights, cfg = load_checkpoint(out / "model.safetensors")
    assert cfg["model"]["d_model"] == 32 and weights
    metrics = json.loads((out / "report" / "metrics.json").read_text())
    assert {"IoU50", "10deg5cm"} <= set(info["val"]) and metrics["iou_variant"] == "official"
    assert metrics["n_gt"] and "iou_exact" in metrics
    assert len(list((out / "data" / "train").glob("*/*_label.pkl"))) == 3
    assert len(list((out / "data" / "val").glob("*/*_label.pkl"))) == 2
    assert "model.safetensors" in capsys.readouterr().out
