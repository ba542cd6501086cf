"""The ablation runner: variant definitions, one tiny train-and-evaluate run, the tables."""

from __future__ import annotations

import json

import pytest
from test_data_helpers import patch_scene

from priorpose.data import nocs_format as nf
from priorpose.errors import UnknownNameError
from priorpose.experiments.ablation import (
    TABLES,
    VARIANTS,
    AblationSettings,
    format_tables,
    run_ablation,
    run_variant,
    variant_latency,
)
from priorpose.train.config import load_run_config


def test_every_table_row_is_a_variant_whose_overrides_load():
    for rows in TABLES.values():
        assert rows[-1] == "full" or "full" in rows
        for name in rows:
            v = VARIANTS[name]
            cfg = load_run_config(v.train_config, list(v.overrides))
            assert cfg.model.get("variant", "joint") in ("joint", "serial", "noprior")
    # the paper's definitions, as toggles
    assert load_run_config("cpu-small", list(VARIANTS["norecon"].overrides)).loss == {
        "use_rec": False, "use_can": False, "use_cam": False}
    assert load_run_config("cpu-small", list(VARIANTS["norecon"].overrides)).model[
        "use_deformation"] is False
    assert VARIANTS["serial"].backend == "priorpose-serial"
    assert load_run_config("cpu-small", list(VARIANTS["dense"].overrides)).model["fusion"] == \
        "dense"


def test_unknown_table_lists_the_valid_ones(tmp_path):
    with pytest.raises(UnknownNameError, match="A"):
        run_ablation(["Z"], AblationSettings(out=str(tmp_path)))


@pytest.fixture()
def tiny_root(tmp_path):
    for i in range(3):
        nf.write_frame(tmp_path / "data" / "train", f"00000/{i:04d}", patch_scene(seed=i))
    nf.write_frame(tmp_path / "data" / "test", "00000/0000", patch_scene(seed=9))
    return tmp_path


def test_a_variant_trains_evaluates_and_is_not_rerun(tiny_root):
    s = AblationSettings(data=str(tiny_root / "data"), out=str(tiny_root / "runs"), steps=2,
                         batch_size=2, extra=("data.n_points=64", "data.crop_size=32"))
    r = run_variant("gauss", 0, s)
    run = tiny_root / "runs" / "gauss-s0"
    assert (run / "result.json").is_file() and r["steps"] == 2 and r["objects"] == 2
    assert set(r["mAP_official"]) >= {"IoU50", "5deg2cm", "10deg5cm"}
    assert all(0 <= x <= 100 for x in r["mAP_official"].values() if x is not None)
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["data"]["priors_dir"].endswith("priors-gaussian")
    assert sorted(p.stem for p in (tiny_root / "runs" / "priors-gaussian").glob("*.npz")) == [
        "bottle", "bowl", "camera", "can", "laptop", "mug"]
    mtime = (run / "result.json").stat().st_mtime_ns
    assert run_variant("gauss", 0, s) == r  # finished: read back
    assert (run / "result.json").stat().st_mtime_ns == mtime


def _row(name, seed, x):
    """A run record of ``name`` with every metric ``x``."""
    return {"variant": name, "seed": seed,
            "mAP_official": {m: x for m in ("IoU50", "IoU75", "5deg2cm", "5deg5cm",
                                            "10deg2cm", "10deg5cm")}}


def _summary(runs, **extra):
    return {"settings": {"steps": 5, "batch_size": 2, "data": "d", "test_split": "test"},
            "runs": runs, **extra}


def test_tables_average_seeds_and_report_the_seed_spread():
    summary = _summary([_row("full", 0, 10.0), _row("full", 1, 20.0), _row("dense", 0, 7.0)],
                       latency={"full": {"ms_per_object_B1": 3.0, "ms_per_object_B8": 1.0}})
    md = format_tables(summary, ["C"])
    assert "| Seeded (k=32) | seeded | 32 | 0.2 | 15.0 |" not in md  # label is the paper's
    full = next(line for line in md.splitlines() if line.startswith("| Full"))
    assert "| 15.0 |" in full and full.rstrip().endswith("| 2 | 3.0 | 1.0 |")
    assert "IoU50 10.0-20.0" in md
    assert any(line.startswith("| Dense self-attn | dense") for line in md.splitlines())


def test_latency_of_a_variant_is_measured():
    lat = variant_latency("k32", repeats=1)
    assert lat["ms_per_object_B1"] > 0 and lat["ms_per_object_B8"] > 0


def test_variants_keep_only_those_rows_and_an_unknown_one_is_named(tiny_root):
    s = AblationSettings(data=str(tiny_root / "data"), out=str(tiny_root / "runs"), steps=1,
                         batch_size=2, extra=("data.n_points=64", "data.crop_size=32"))
    with pytest.raises(UnknownNameError, match="'dense'.*noprior"):
        run_ablation(["A"], s, variants=["dense"])  # a Table C row, not one of A's
    summary = run_ablation(["A"], s, seeds=[0], full_seeds=[0], variants=["noprior", "full"],
                           log=lambda *_: None)
    assert [(r["variant"], r["seed"]) for r in summary["runs"]] == [("noprior", 0), ("full", 0)]
    assert sorted(p.name for p in (tiny_root / "runs").iterdir() if p.is_dir()) == [
        "full-s0", "noprior-s0"]
    md = (tiny_root / "runs" / "tables.md").read_text()
    rows = [line.split(" | ")[0] for line in md.splitlines() if line.startswith("| ")][1:]
    assert rows == ["| No-Prior", "| Full"]


def test_every_variant_with_two_seeds_gets_its_spread():
    summary = _summary([_row("noprior", 0, 4.0), _row("noprior", 1, 6.0), _row("full", 0, 10.0),
                        _row("full", 1, 20.0)])
    md = format_tables(summary, ["A"])
    assert "Seed noise, No-Prior over seeds [0, 1]: IoU50 4.0-6.0" in md
    assert "Seed noise, Full over seeds [0, 1]: IoU50 10.0-20.0" in md
