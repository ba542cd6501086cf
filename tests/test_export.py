"""ONNX and TorchScript exports of the network equal PyTorch on rendered objects; the neural
backend's onnxruntime runtime gives PyTorch's poses (docs/deploy.md)."""

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from priorpose.backends.neural import NeuralBackend, onnx_cache_path  # noqa: E402
from priorpose.core import CameraIntrinsics, load_default_priors  # noqa: E402
from priorpose.deploy import TOLERANCE, check_export, observation_batches, rendered_frames  # noqa: E402
from priorpose.errors import CheckpointError, ConfigError  # noqa: E402
from priorpose.estimator import EstimatorConfig, PoseEstimator  # noqa: E402
from priorpose.models import NetInputs, NetOutputs, PriorPoseNet  # noqa: E402
from priorpose.models.export import (  # noqa: E402
    OnnxRuntimeNetwork,
    export_network,
    read_export_info,
    routing_from_tensors,
    routing_names,
    routing_tensors,
)
from tests.test_model_helpers import TINY  # noqa: E402

# six embedding tables: the category id is a real input of the graph
CFG = TINY.replace(n_categories=6)


def _net(seed: int) -> PriorPoseNet:
    torch.manual_seed(seed)
    return PriorPoseNet(CFG).eval()


def _estimator(backend: NeuralBackend) -> PoseEstimator:
    return PoseEstimator(EstimatorConfig(segmenter=None), backend, load_default_priors())


@pytest.fixture(scope="module")
def net():
    return _net(0)


@pytest.fixture(scope="module")
def batches(net):
    """The objects of two rendered frames, as the estimator gives them to the backend."""
    K = CameraIntrinsics(577.5 / 3, 577.5 / 3, 319.5 / 3, 239.5 / 3, 213, 160)
    est = _estimator(NeuralBackend(net))
    out = observation_batches(est, rendered_frames(2, seed=3, camera=K))
    assert sum(len(b) for b in out) >= 4
    return out


@pytest.fixture(scope="module")
def onnx_b1(net):
    """The backend's own export (batch 1, into the test's cache folder)."""
    backend = NeuralBackend(net, runtime="onnxruntime")
    path = onnx_cache_path(net)
    assert backend.onnx is not None and backend.onnx.path == path and path.is_file()
    return path


@pytest.fixture(scope="module")
def onnx_b3(net, tmp_path_factory):
    return export_network(net, tmp_path_factory.mktemp("onnx") / "tiny-b3.onnx", "onnx", 3)


def test_onnx_matches_pytorch_on_rendered_objects(net, batches, onnx_b1, onnx_b3):
    for path in (onnx_b1, onnx_b3):  # batch 3: frames of 2 or 4+ objects are split and padded
        check = check_export(NeuralBackend(net), path, batches)
        assert check.ok and check.worst < TOLERANCE, check.summary()
        assert check.objects == sum(len(b) for b in batches)
        assert set(check.max_abs_diff) == {"nocs", "reliability", "model", "rotation",
                                           "translation", "size"}
    info = read_export_info(onnx_b3)
    assert info.format == "onnx" and info.batch_size == 3 and info.config == CFG
    assert info.inputs[:5] == ("points", "crop", "crop_index", "category_id", "prior")
    assert info.inputs[5:] == routing_names(CFG)


def test_padding_does_not_change_an_objects_outputs(net, batches, onnx_b3):
    """An object's outputs are the same alone (padded to 3 by copies) as beside others."""
    ort = OnnxRuntimeNetwork(onnx_b3)
    backend = NeuralBackend(net)
    batch = max(batches, key=len)
    together = ort(backend.network_inputs(batch))
    alone = ort(backend.network_inputs(batch.subset([1])))
    assert isinstance(together, NetOutputs) and together.model is not None
    for k in ("nocs", "rotation", "size"):
        assert torch.allclose(getattr(alone, k)[0], getattr(together, k)[1], atol=1e-5)


def test_onnxruntime_threads_sleep_between_calls(onnx_b1):
    """Idle intra-op threads must not spin: on a small CPU spinning ones take the cores from
    the rest of `predict` (docs/deploy.md: 2x at batch 1 on 2 cores)."""
    opts = OnnxRuntimeNetwork(onnx_b1, 2).session.get_session_options()
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert opts.intra_op_num_threads == 2


def test_torchscript_equals_pytorch_at_any_batch(net, batches, tmp_path):
    path = export_network(net, tmp_path / "tiny.pt", "torchscript")
    check = check_export(NeuralBackend(net), path, batches)  # batches of 2 and more objects
    assert check.ok and check.worst <= 1e-6, check.summary()
    assert read_export_info(path).batch_size is None


def test_onnxruntime_backend_gives_pytorchs_poses(net, batches, onnx_b1):
    frames = [(b.frame, b.detections) for b in batches]
    torch_est = _estimator(NeuralBackend(net))
    ort_est = _estimator(NeuralBackend(net, runtime="onnxruntime", onnx_file=onnx_b1))
    n = 0
    for frame, dets in frames:
        for a, b in zip(torch_est.predict(frame, dets), ort_est.predict(frame, dets)):
            assert a.status == b.status and a.category == b.category
            np.testing.assert_allclose(b.rotation, a.rotation, atol=TOLERANCE)
            np.testing.assert_allclose(b.translation, a.translation, atol=TOLERANCE)
            np.testing.assert_allclose(b.size, a.size, atol=TOLERANCE)
            np.testing.assert_allclose(b.reconstruction.points_nocs,
                                       a.reconstruction.points_nocs, atol=TOLERANCE)
            n += 1
    assert n >= 4


def test_routing_given_or_computed_gives_the_same_outputs(net, batches):
    inputs = NeuralBackend(net).network_inputs(batches[0])
    routing = net.routing(inputs.points, inputs.prior)
    again = routing_from_tensors(CFG, routing_tensors(routing))
    with torch.no_grad():
        a, b = net(inputs), net(inputs, again)
    for k, x, y in zip(NetOutputs._fields, a, b):
        assert torch.equal(x, y), k


def test_noprior_routing_has_no_prior_seeds():
    cfg = CFG.replace(variant="noprior")
    names = routing_names(cfg)
    assert "seed_prior" not in names and "seed_obs" in names
    net = PriorPoseNet(cfg).eval()
    x = NetInputs(points=torch.randn(2, cfg.n_obs, 3) * 0.05 + torch.tensor([0, 0, 0.7]),
                  crop=torch.rand(2, 3, 32, 32),
                  crop_index=torch.randint(0, 32 * 32, (2, cfg.n_obs)),
                  category_id=torch.tensor([0, 1]))
    r = net.routing(x.points)
    assert set(routing_tensors(r)) == set(names) and r.seeds.seed_prior is None
    with torch.no_grad():
        assert torch.equal(net(x).nocs, net(x, r).nocs)


def test_onnx_file_of_other_weights_is_refused(onnx_b1):
    with pytest.raises(CheckpointError, match="not exported from this backend's weights"):
        NeuralBackend(_net(1), runtime="onnxruntime", onnx_file=onnx_b1)


def test_runtime_options_are_checked(net, tmp_path):
    with pytest.raises(ConfigError, match="runtime 'tensorrt' is not valid"):
        NeuralBackend(net, runtime="tensorrt")
    with pytest.raises(ConfigError, match="runs on the CPU"):
        NeuralBackend(net, device="cuda", runtime="onnxruntime")
    with pytest.raises(ConfigError, match="only read by runtime 'onnxruntime'"):
        NeuralBackend(net, onnx_file="x.onnx")
    with pytest.raises(ConfigError, match="export format 'tflite' is not valid"):
        export_network(net, tmp_path / "x", "tflite")
    bad = tmp_path / "not.onnx"
    bad.write_bytes(b"\x08\x01garbage")
    with pytest.raises(CheckpointError):
        read_export_info(bad)


def test_export_command_writes_and_checks_a_checkpoint(net, tmp_path, capsys):
    from priorpose.cli import main
    from priorpose.train.checkpoint import save_weights

    ckpt = save_weights(tmp_path / "tiny.safetensors", net.state_dict(), {"model": CFG.to_dict()})
    out = tmp_path / "tiny.pt"
    rc = main(["export", "--model", str(ckpt), "--format", "torchscript", "--out", str(out),
               "--check-frames", "1"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert out.is_file() and f"wrote {out}" in text
    assert "max abs diff to PyTorch on" in text and "(ok, tolerance 0.0001)" in text
    assert read_export_info(out).config == CFG


def test_export_command_refuses_a_model_without_network(capsys):
    from priorpose.cli import main

    assert main(["export", "--model", "geometric", "--format", "onnx"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "backend 'geometric', which has no network" in err and "'priorpose'" in err


def test_bench_runtimes_times_both_runtimes(net, onnx_b1, onnx_b3, tmp_path):
    from priorpose.deploy import bench_runtimes, network_estimator
    from priorpose.train.checkpoint import save_weights

    ckpt = save_weights(tmp_path / "tiny.safetensors", net.state_dict(), {"model": CFG.to_dict()})
    est = network_estimator(ckpt)
    assert isinstance(est.backend, NeuralBackend) and est.backend.net.cfg == CFG
    K = CameraIntrinsics(577.5 / 4, 577.5 / 4, 319.5 / 4, 239.5 / 4, 160, 120)
    frames = rendered_frames(1, seed=5, camera=K)
    rows = bench_runtimes(ckpt, {1: onnx_b1, 3: onnx_b3}, batches=(1, 3), threads=1, repeats=1,
                          frames=frames)
    got = {(r["what"], r["runtime"], r["batch"]) for r in rows}
    assert got == {("network", rt, b) for rt in ("torch", "onnxruntime") for b in (1, 3)} | {
        ("predict", rt, "frame") for rt in ("torch", "onnxruntime")}
    assert all(r["ms"] > 0 and r["ms_per_object"] > 0 for r in rows)
