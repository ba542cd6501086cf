import numpy as np
import pytest
import torch

pytest.importorskip("priorpose.backends.base")

from priorpose.backends.base import Backend, ObservationBatch  # noqa: E402
from priorpose.backends.neural import NeuralBackend, register_neural_backends  # noqa: E402
from priorpose.core import CategoryPrior, Detection, PoseStatus  # noqa: E402
from priorpose.errors import CheckpointError  # noqa: E402
from priorpose.models import PriorPoseNet  # noqa: E402
from priorpose.observation import ObjectObservation  # noqa: E402
from tests.test_model_helpers import TINY, make_batch  # noqa: E402


class _Reg:
    def __init__(self):
        self.items = {}

    def register(self, name, factory, description=""):
        self.items[name] = factory


def _batch(categories):
    inputs, _ = make_batch(B=len(categories))
    S = TINY.crop_size
    obs = [ObjectObservation(points=inputs.points[i].numpy(), pixels=np.zeros((64, 2), np.int64),
                             crop=(inputs.crop[i].permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                             crop_index=inputs.crop_index[i].numpy(), window=np.array([0, 0, S, S]),
                             n_valid=64) for i in range(len(categories))]
    priors = [CategoryPrior(c, inputs.prior[0].numpy()) for c in categories]
    dets = [Detection(mask=np.ones((8, 8), bool), category=c, score=0.8) for c in categories]
    return ObservationBatch(None, dets, obs, list(categories), priors)  # type: ignore[arg-type]


@pytest.mark.parametrize("variant", ["joint", "noprior"])
def test_backend_estimates_with_extras(variant):
    torch.manual_seed(0)
    backend = NeuralBackend(PriorPoseNet(TINY.replace(variant=variant)), batch_size=1)
    assert isinstance(backend, Backend)
    batch = _batch(["mug", "spoon", "bowl"])
    poses = backend.estimate(batch)
    assert [p.status for p in poses] == [PoseStatus.OK, PoseStatus.UNKNOWN_CATEGORY, PoseStatus.OK]
    p = poses[0]
    assert p.extras["nocs"].shape == (64, 3) and p.extras["reliability"].shape == (64,)
    assert "model_points" not in p.extras  # the reconstruction is typed, not an extras entry
    if variant == "noprior":
        assert p.reconstruction is None
    else:
        # the network's own (M, 3) NOCS output, unchanged, for the refiners and the viewer
        net = backend.net
        x = backend.network_inputs(batch.subset([0]))
        with torch.no_grad():
            model = net(x).model[0].numpy()
        assert p.reconstruction.source == "priorpose" and p.reconstruction.n_points == 32
        np.testing.assert_array_equal(p.reconstruction.points_nocs, model)
        assert "reconstruction=32 pts" in repr(p)
    u = p.extras["umeyama_pose"]
    assert np.asarray(u["rotation"]).shape == (3, 3) and len(u["translation"]) == 3
    assert p.score == pytest.approx(0.8)


def test_registration_and_checkpoint_requirement():
    reg = _Reg()
    register_neural_backends(reg)
    assert set(reg.items) == {"priorpose", "priorpose-serial", "priorpose-noprior"}

    class Ctx:
        checkpoint = None
        device = "cpu"
        seed = 0

    with pytest.raises(CheckpointError, match="checkpoint"):
        reg.items["priorpose"](Ctx())
    b = reg.items["priorpose-serial"](Ctx(), random_init=True)
    assert b.net.cfg.variant == "serial"


def test_backend_loads_a_saved_checkpoint(tmp_path):
    ckpt = pytest.importorskip("priorpose.train.checkpoint")
    torch.manual_seed(0)
    net = PriorPoseNet(TINY).eval()
    path = ckpt.save_weights(tmp_path / "m.safetensors", net.state_dict(),
                             {"model": TINY.to_dict()})
    reg = _Reg()
    register_neural_backends(reg)

    class Ctx:
        checkpoint = path
        device = "cpu"
        seed = 0

    backend = reg.items["priorpose"](Ctx())
    batch = _batch(["mug"])
    a = backend.estimate(batch)[0]
    b = NeuralBackend(net).estimate(batch)[0]
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-6)
    with pytest.raises(CheckpointError, match="priorpose"):
        reg.items["priorpose-noprior"](Ctx())


def test_estimator_uses_the_networks_input_sizes(small_camera, make_box_scene):
    """A learned backend imposes its trained point count and crop size on the estimator."""
    from priorpose import PoseEstimator, RGBDFrame
    from priorpose.plugin import build_components

    est = PoseEstimator.from_config(
        {"backend": {"name": "priorpose", "random_init": True, "preset": "cpu-small"},
         "n_points": 1024, "crop_size": 224},
        components=build_components(disabled=set(), load_entrypoints=False))
    assert (est.n_points, est.crop_size) == (512, 96)
    color, depth, masks = make_box_scene(small_camera, [(40, 30, 30, 0.6)])
    poses = est.predict(RGBDFrame(color, depth, small_camera), [Detection(masks[0], "mug")])
    assert poses[0].ok and poses[0].extras["nocs"].shape == (512, 3)


def test_pose_source_umeyama_returns_the_correspondence_fit():
    torch.manual_seed(0)
    backend = NeuralBackend(PriorPoseNet(TINY), pose_source="umeyama")
    pose = backend.estimate(_batch(["mug"]))[0]
    u = pose.extras["umeyama_pose"]
    np.testing.assert_allclose(pose.rotation, u["rotation"], atol=1e-6)
    np.testing.assert_allclose(pose.translation, u["translation"], atol=1e-6)
    assert "regressed_pose" in pose.extras
    with pytest.raises(Exception, match="pose_source"):
        NeuralBackend(PriorPoseNet(TINY), pose_source="icp")
