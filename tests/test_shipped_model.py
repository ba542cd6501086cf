"""The model and classifier that ship inside the package: they load, verify and work."""

import numpy as np
import pytest

from priorpose import PoseEstimator
from priorpose.core import is_y_symmetric, pose_error
from priorpose.estimator.config import PRESET_DIR, load_config
from priorpose.synth import render_scene, sample_scene
from priorpose.synth.noise import DepthNoise
from priorpose.train.checkpoint import load_checkpoint


@pytest.fixture(scope="module")
def scenes():
    # test-split instances: never seen in training
    return [render_scene(sample_scene(s, split="test", n_objects=5), noise=DepthNoise())
            for s in (123, 124, 125)]


@pytest.fixture(scope="module")
def scene(scenes):
    return scenes[1]


@pytest.fixture(scope="module")
def estimator():
    return PoseEstimator.from_config("priorpose")


def test_shipped_checkpoint_verifies_and_is_small():
    from priorpose.models.registry import get_model

    cfg = load_config("priorpose")  # names the model; the model's record names the file
    path = get_model(cfg.model).weights.path
    assert path.parent == (PRESET_DIR / "../../assets/models").resolve()
    assert path.stat().st_size < 20 * 2**20
    state, config = load_checkpoint(path)  # checks the SHA-256 sidecar
    assert config["model"]["variant"] == "joint" and len(state) > 10


def test_shipped_model_estimates_unseen_instances(scenes, estimator):
    """Errors of the shipped model on 13 unseen objects, bounded by what it measurably does
    (docs/model_zoo.md): a random rotation would give a median near 120 degrees (60 for the
    y-axis angle of symmetric objects)."""
    errs, sym_rot = [], []
    for scene in scenes:
        gts = [o for o in scene.objects if not o.is_distractor and o.n_pixels >= 400]
        poses = estimator.predict(scene.frame, scene.detections(min_pixels=400))
        assert len(poses) == len(gts)
        for o, p in zip(gts, poses):
            assert p.ok and p.category == o.category
            assert p.reconstruction.points_nocs.shape[1] == 3
            sym = is_y_symmetric(o.category, o.handle_visible)
            e = pose_error(p, type(p)(o.category, o.rotation, o.translation, o.size), sym)
            errs.append(e)
            if sym:
                sym_rot.append(e.rotation_deg)
    errs = np.array(errs)
    assert len(errs) >= 10 and len(sym_rot) >= 4
    assert np.median(errs[:, 1]) < 3.0  # translation, cm
    assert np.median(errs[:, 2]) < 0.25  # relative size
    assert np.median(sym_rot) < 12.0  # y axis of symmetric objects, degrees
    assert np.median(errs[:, 0]) < 45.0  # all rotations, degrees


def test_predict_without_masks_uses_segmenter_and_classifier(scene, estimator):
    poses = estimator.predict(scene.frame)
    gts = {o.category for o in scene.objects if not o.is_distractor and o.n_pixels >= 400}
    found = {p.category for p in poses if p.ok}
    assert len(poses) >= 2 and len(found & gts) >= 2


def test_an_objects_pose_does_not_depend_on_the_other_detections(scene, estimator):
    """Adding, removing or reordering detections leaves every other object's pose unchanged."""
    from priorpose.core import Detection

    dets = scene.detections(min_pixels=400)
    assert len(dets) >= 2
    alone = [estimator.predict(scene.frame, [d])[0] for d in dets]
    empty = Detection(np.zeros_like(dets[0].mask), dets[0].category, 1.0)
    mixed = estimator.predict(scene.frame, [empty, *dets[::-1]])
    assert not mixed[0].ok
    for a, b in zip(alone, mixed[1:][::-1]):
        assert a.ok and b.ok and a.category == b.category
        np.testing.assert_allclose(b.rotation, a.rotation, atol=1e-4)
        np.testing.assert_allclose(b.translation, a.translation, atol=1e-5)
        np.testing.assert_allclose(b.size, a.size, atol=1e-5)
