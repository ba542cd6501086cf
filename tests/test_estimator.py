"""The PoseEstimator API: config handling, batching, per-object failures, stages."""

import dataclasses
import types

import numpy as np
import pytest

from priorpose import (
    CategoryPrior,
    ConfigError,
    Detection,
    InvalidInputError,
    ObjectPose,
    PoseEstimator,
    PoseStatus,
    RGBDFrame,
    UnknownBackendError,
)
from priorpose.backends.base import Backend
from priorpose.errors import UnknownNameError
from priorpose.estimator import available_presets, load_config
from priorpose.plugin import build_components, hookimpl


class CentroidBackend(Backend):
    """A real (crude) backend: identity rotation, centroid translation, extent as size."""

    name = "centroid"

    def __init__(self, fail_on: str | None = None):
        self.fail_on = fail_on
        self.batch_sizes: list[int] = []

    def estimate(self, batch):
        self.batch_sizes.append(len(batch))
        if self.fail_on in batch.categories:
            raise RuntimeError(f"cannot handle {self.fail_on}")
        out = []
        for pts, cat in zip(batch.points, batch.categories):
            ext = pts.max(0) - pts.min(0)
            out.append(ObjectPose(cat, np.eye(3), pts.mean(0), ext))
        return out


def _components():
    plug = types.SimpleNamespace()

    @hookimpl
    def priorpose_register_backends(registry):
        registry.register("centroid", lambda context, fail_on=None: CentroidBackend(fail_on))

    plug.priorpose_register_backends = priorpose_register_backends
    return build_components(disabled=set(), load_entrypoints=False, extra_plugins={"t": plug})


@pytest.fixture
def prior_dir(tmp_path):
    rng = np.random.default_rng(0)
    for cat in ("mug", "can"):
        CategoryPrior(cat, rng.uniform(-0.3, 0.3, (64, 3))).save(tmp_path / f"{cat}.npz")
    return tmp_path


@pytest.fixture
def scene(small_camera, make_box_scene):
    color, depth, masks = make_box_scene(small_camera, [(20, 20, 20, 0.6), (90, 50, 25, 0.7)])
    return RGBDFrame(color, depth, small_camera), masks


def _est(prior_dir, **kw):
    cfg = {"backend": "centroid", "priors": str(prior_dir), "n_points": 64, "crop_size": 32, **kw}
    return PoseEstimator.from_config(cfg, components=_components())


def test_predict_one_batch_in_order(prior_dir, scene):
    frame, masks = scene
    est = _est(prior_dir)
    poses = est.predict(frame, [Detection(masks[1], "can"), Detection(masks[0], "mug")])
    assert [p.category for p in poses] == ["can", "mug"]
    assert all(p.ok for p in poses)
    assert est.backend.batch_sizes == [2]
    assert poses[0].translation[2] == pytest.approx(0.7, abs=1e-5)
    assert poses[1].translation[2] == pytest.approx(0.6, abs=1e-5)
    # deterministic for a seed
    again = est.predict(frame, [Detection(masks[1], "can"), Detection(masks[0], "mug")])
    np.testing.assert_array_equal(again[0].translation, poses[0].translation)


def test_bad_objects_do_not_affect_others(prior_dir, scene):
    frame, masks = scene
    est = _est(prior_dir, min_points=10)
    tiny = np.zeros_like(masks[0])
    tiny[100, 100:103] = True
    empty = np.zeros_like(masks[0])
    poses = est.predict(frame, [Detection(masks[0], "mug"), Detection(tiny, "mug"),
                                Detection(empty, "can"), Detection(masks[1], "teapot")])
    assert poses[0].ok
    assert poses[1].status is PoseStatus.TOO_FEW_POINTS and "3 valid depth" in poses[1].message
    assert poses[2].status is PoseStatus.EMPTY_MASK
    assert poses[3].status is PoseStatus.UNKNOWN_CATEGORY and "['can', 'mug']" in poses[3].message


def test_backend_failure_is_isolated(prior_dir, scene):
    frame, masks = scene
    est = _est(prior_dir, backend={"name": "centroid", "fail_on": "can"})
    poses = est.predict(frame, [Detection(masks[0], "mug"), Detection(masks[1], "can")])
    assert poses[0].ok
    assert poses[1].status is PoseStatus.BACKEND_FAILED and "cannot handle can" in poses[1].message


def test_config_errors(prior_dir, tmp_path):
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \[.bakend.\].*Valid"):
        _est(prior_dir, bakend="x")
    with pytest.raises(UnknownBackendError, match="Available"):
        _est(prior_dir, backend="nope")
    with pytest.raises(ConfigError, match="fail_onn"):
        _est(prior_dir, backend={"name": "centroid", "fail_onn": 1})
    with pytest.raises(ConfigError, match="n_points"):
        _est(prior_dir, n_points=0)
    with pytest.raises(ConfigError, match="outlier_factor"):
        _est(prior_dir, outlier_factor=0.5)
    with pytest.raises(ConfigError, match="outlier_factor"):
        _est(prior_dir, outlier_factor="3")
    with pytest.raises(UnknownNameError, match="preset 'nosuch'"):
        load_config("nosuch")
    assert "default" in available_presets()
    bad = tmp_path / "c.yaml"
    bad.write_text("backend: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    good = tmp_path / "c.toml"
    good.write_text('backend = "centroid"\npriors = "priors"\n')
    cfg = load_config(good, device="cuda")
    assert cfg.backend.name == "centroid" and cfg.device == "cuda"
    assert cfg.priors == str(tmp_path / "priors")  # relative to the config file


def test_every_stage_is_selected_by_name():
    """backend, segmenter, classifier and refine all take ``{name: ..., **params}``; the
    refiner's old ``method`` key still works with a DeprecationWarning, and with ``name``
    present ``method`` is the refiner's own parameter (ICP's)."""
    from priorpose.estimator.config import EstimatorConfig

    cfg = EstimatorConfig.from_dict({"backend": {"name": "geometric"}, "refine": {
        "name": "icp", "method": "point_to_point"}, "segmenter": {"name": "tabletop"}})
    assert cfg.refine.name == "icp" and cfg.refine.params == {"method": "point_to_point"}
    assert cfg.to_dict()["refine"] == {"name": "icp", "method": "point_to_point"}
    assert EstimatorConfig.from_dict(cfg.to_dict()) == dataclasses.replace(cfg, source="")
    with pytest.warns(DeprecationWarning, match=r"refine.*\{name: 'align'\}"):
        old = EstimatorConfig.from_dict({"refine": {"method": "align", "max_iterations": 3}})
    assert old.refine.name == "align" and old.refine.params == {"max_iterations": 3}
    assert old.to_dict()["refine"] == {"name": "align", "max_iterations": 3}
    with pytest.raises(ConfigError, match="refine needs a 'name' key"):
        EstimatorConfig.from_dict({"refine": {"with_scale": True}})
    with pytest.raises(ConfigError, match="segmenter needs a 'name' key"):
        EstimatorConfig.from_dict({"segmenter": {"method": "tabletop"}})  # refine only


def test_input_errors(prior_dir, scene, small_camera):
    frame, masks = scene
    est = _est(prior_dir, segmenter=None)
    with pytest.raises(InvalidInputError, match="RGBDFrame"):
        est.predict(frame.color)  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match="no segmenter"):
        est.predict(frame)
    with pytest.raises(InvalidInputError, match="mask is"):
        est.predict(frame, [Detection(np.zeros((5, 5), bool), "mug")])
    with pytest.raises(ConfigError, match="classifier"):
        est.predict(frame, [Detection(masks[0])])


def test_predict_without_detections_uses_segmenter(prior_dir, small_camera):
    """A tilted table with two boxes on it: the tabletop segmenter finds both."""
    K = small_camera
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    # table plane seen at an angle: depth grows towards the top of the image
    depth = (0.9 - 0.002 * (v - K.cy)).astype(np.float32)
    masks = []
    for u0, v0 in ((30, 60), (100, 55)):
        m = (u >= u0) & (u < u0 + 18) & (v >= v0) & (v < v0 + 18)
        depth[m] -= 0.06
        masks.append(m)
    frame = RGBDFrame(np.full((K.height, K.width, 3), 120, np.uint8), depth, K)
    est = _est(prior_dir, segmenter={"name": "tabletop", "min_cluster_pixels": 50})
    dets = est.segmenter.segment(frame)
    assert len(dets) == 2
    for m in masks:
        ious = [(d.mask & m).sum() / (d.mask | m).sum() for d in dets]
        assert max(ious) > 0.8
    with pytest.raises(ConfigError, match="classifier"):
        est.predict(frame)  # class-agnostic detections and no classifier: clear error


def test_dotted_overrides_set_one_parameter_of_a_section():
    cfg = load_config("default", **{"refine.registration": "upright", "refine.workers": 2})
    assert cfg.refine.name == "align"  # the section's other keys stay
    assert cfg.refine.params == {"registration": "upright", "workers": 2}
    assert load_config("default").refine.params == {}  # the preset itself is untouched
    # a stage given by name becomes a mapping; a plain key still replaces the whole section
    assert load_config({"model": "priorpose.cpu-small-v7", "refine": "icp"},
                       **{"refine.with_scale": True}).refine.params == {"with_scale": True}
    assert load_config("default", refine={"name": "icp"}).refine.params == {}
    with pytest.raises(ConfigError, match="min_points is int"):
        load_config("default", **{"min_points.x": 1})
    with pytest.raises(ConfigError, match="empty part"):
        load_config("default", **{"refine..x": 1})
    with pytest.raises(ConfigError, match="registration 'bogus' is not valid"):
        PoseEstimator.from_config("default", **{"refine.registration": "bogus"})
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) \['workerz'\]"):
        PoseEstimator.from_config("default", **{"refine.workerz": 2})


def test_none_overrides_keep_config_values(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("backend: centroid\ncheckpoint: w.safetensors\n")
    loaded = load_config(cfg, checkpoint=None, device=None)
    assert loaded.checkpoint == str(tmp_path / "w.safetensors") and loaded.device == "cpu"


def test_checkpoint_given_by_the_caller_is_relative_to_the_cwd(tmp_path, monkeypatch):
    cfg_dir = tmp_path / "cfgs"
    cfg_dir.mkdir()
    (cfg_dir / "c.yaml").write_text("backend: centroid\ncheckpoint: w.safetensors\n")
    assert load_config(cfg_dir / "c.yaml").checkpoint == str(cfg_dir / "w.safetensors")
    monkeypatch.chdir(tmp_path)
    got = load_config(cfg_dir / "c.yaml", checkpoint="runs/r1")
    assert got.checkpoint == str(tmp_path / "runs" / "r1")
    assert load_config(cfg_dir / "c.yaml", checkpoint="/abs/w").checkpoint == "/abs/w"


# ------------------------------------------------------------------ misbehaving plugins
class _BadRefiner:
    """Refines by moving t 1 cm, but misbehaves on ``bad_on``: ``mode`` says how."""

    def __init__(self, mode, bad_on="can"):
        self.mode, self.bad_on = mode, bad_on

    def refine(self, batch, poses):
        out = []
        for cat, p in zip(batch.categories, poses):
            if cat != self.bad_on:
                out.append(p.replace(translation=p.translation + 0.01))
            elif self.mode == "nan_in_place":
                p.translation[:] = np.nan  # writes into the pose it was given
                out.append(p)
            elif self.mode == "raise":
                raise RuntimeError("refiner bug")
            else:
                out.append("not a pose")
        return out


class _BadClassifier:
    def classify(self, batch):
        raise RuntimeError("classifier bug")


class _MutatingBackend(CentroidBackend):
    """Returns poses of which the can's is turned into a reflection after construction."""

    def estimate(self, batch):
        out = super().estimate(batch)
        for cat, p in zip(batch.categories, out):
            if cat == "can":
                p.rotation[:] = np.diag([1.0, 1.0, -1.0])
        return out


def _misbehaving_components(refine_mode=None):
    plug = types.SimpleNamespace()

    @hookimpl
    def priorpose_register_backends(registry):
        registry.register("centroid", lambda context, fail_on=None: CentroidBackend(fail_on))
        registry.register("mutating", lambda context: _MutatingBackend())
        registry.register("strings", lambda context: types.SimpleNamespace(
            name="strings", estimate=lambda batch: ["x"] * len(batch)))

        def broken(context):
            raise RuntimeError("factory bug")
        registry.register("broken", broken)

    @hookimpl
    def priorpose_register_refiners(registry):
        registry.register("bad", lambda context, mode="raise": _BadRefiner(mode))

    @hookimpl
    def priorpose_register_classifiers(registry):
        registry.register("bad", lambda context: _BadClassifier())

    plug.priorpose_register_backends = priorpose_register_backends
    plug.priorpose_register_refiners = priorpose_register_refiners
    plug.priorpose_register_classifiers = priorpose_register_classifiers
    return build_components(disabled=set(), load_entrypoints=False, extra_plugins={"t": plug})


def _bad_est(prior_dir, **kw):
    cfg = {"backend": "centroid", "priors": str(prior_dir), "n_points": 64, "crop_size": 32, **kw}
    return PoseEstimator.from_config(cfg, components=_misbehaving_components())


@pytest.mark.parametrize("mode", ["nan_in_place", "raise", "not_a_pose"])
def test_a_misbehaving_refiner_costs_only_its_object_the_refinement(prior_dir, scene, mode):
    frame, masks = scene
    plain = _bad_est(prior_dir).predict(frame, [Detection(masks[0], "mug"),
                                                Detection(masks[1], "can")])
    est = _bad_est(prior_dir, refine={"name": "bad", "mode": mode})
    mug, can = est.predict(frame, [Detection(masks[0], "mug"), Detection(masks[1], "can")])
    assert mug.ok and can.ok
    np.testing.assert_allclose(mug.translation, plain[0].translation + 0.01)  # refined
    np.testing.assert_array_equal(can.translation, plain[1].translation)  # kept, unharmed
    assert "refine_error" in can.extras and "refine_error" not in mug.extras
    import json

    json.dumps(can.to_dict())  # still valid JSON (no NaN)


@pytest.mark.parametrize("backend", ["mutating", "strings"])
def test_invalid_backend_output_fails_only_the_objects_it_concerns(prior_dir, scene, backend):
    frame, masks = scene
    mug, can = _bad_est(prior_dir, backend=backend).predict(
        frame, [Detection(masks[0], "mug"), Detection(masks[1], "can")])
    assert can.status is PoseStatus.BACKEND_FAILED
    if backend == "mutating":
        assert mug.ok and "proper rotation" in can.message
    else:
        assert mug.status is PoseStatus.BACKEND_FAILED and "not an ObjectPose" in mug.message


def test_a_failing_classifier_fails_only_the_unlabeled_objects(prior_dir, scene):
    frame, masks = scene
    est = _bad_est(prior_dir, classifier="bad")
    labeled, unlabeled = est.predict(frame, [Detection(masks[0], "mug"), Detection(masks[1])])
    assert labeled.ok
    assert unlabeled.status is PoseStatus.BACKEND_FAILED and "classifier bug" in unlabeled.message


def test_a_failing_factory_is_a_plugin_error_naming_it(prior_dir):
    from priorpose.errors import PluginError

    with pytest.raises(PluginError, match="backend 'broken' failed to build.*factory bug"):
        _bad_est(prior_dir, backend="broken")


def test_pose_does_not_depend_on_other_detections():
    """With the shipped network: reordering the detections or adding one that fails before
    the backend leaves every pose bitwise unchanged; a different batch (an object alone)
    changes it by float32 round-off of the batched kernels only."""
    from priorpose.synth import render_scene, sample_scene

    r = render_scene(sample_scene(11, split="test", n_objects=3, n_distractors=0))
    objs = [o for o in r.objects if not o.is_distractor and o.n_pixels > 200]
    assert len(objs) >= 2
    dets = [Detection(r.instance_mask == o.instance_id, o.category) for o in objs]
    empty = Detection(np.zeros_like(dets[0].mask), "mug")
    est = PoseEstimator.from_config("priorpose")
    first = est.predict(r.frame, dets)
    shuffled = est.predict(r.frame, [empty, *dets[::-1]])
    assert shuffled[0].status is PoseStatus.EMPTY_MASK
    for a, b in zip(first, shuffled[1:][::-1]):
        np.testing.assert_array_equal(a.sRT, b.sRT)
        np.testing.assert_array_equal(a.size, b.size)
    for a, d in zip(first, dets):
        alone = est.predict(r.frame, [d])[0]
        np.testing.assert_allclose(alone.sRT, a.sRT, atol=1e-5)
