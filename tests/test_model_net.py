import io

import pytest
import torch

from priorpose.errors import ConfigError, InvalidInputError, ShapeError, UnknownNameError
from priorpose.losses import LossConfig, PriorPoseLoss
from priorpose.models import (
    PRESETS,
    ModelConfig,
    NetOutputs,
    PriorPoseNet,
    build_image_encoder,
    get_preset,
    register_builtin_image_encoders,
    split_batch,
)
from tests.test_model_helpers import TINY, make_batch


@pytest.mark.parametrize("variant", ["joint", "serial", "noprior"])
@pytest.mark.parametrize("fusion", ["seeded", "dense"])
def test_output_shapes(variant, fusion):
    torch.manual_seed(0)
    net = PriorPoseNet(TINY.replace(variant=variant, fusion=fusion))
    inputs, _ = make_batch(B=2)
    out = net(inputs if variant != "noprior" else inputs._replace(prior=None))
    assert isinstance(out, NetOutputs)
    assert out.nocs.shape == (2, 64, 3) and out.reliability.shape == (2, 64)
    assert out.rotation.shape == (2, 3, 3) and out.translation.shape == (2, 3)
    assert out.size.shape == (2, 3) and (out.size > 0).all()
    assert ((out.reliability >= 0) & (out.reliability <= 1)).all()
    R = out.rotation
    assert torch.allclose(R.transpose(1, 2) @ R, torch.eye(3).expand(2, 3, 3), atol=1e-5)
    if variant == "noprior":
        assert out.model is None
    else:
        assert out.model.shape == (2, 32, 3)
    assert out.check(inputs.check()) == {"B": 2, "N": 64, "S": 32, "M": 32}


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)
    net = PriorPoseNet(TINY)
    inputs, gt = make_batch(B=2)
    inputs = inputs._replace(category_id=torch.tensor([0, 1]))
    out = net(inputs)
    loss = PriorPoseLoss(LossConfig(tau_can=1.0, tau_cam=1.0))(out, gt)
    assert all(loss[k] > 0 for k in ("rec", "can", "cam"))
    loss["total"].backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().max() == 0]
    assert missing == []


def test_translation_and_scale_equivariance():
    """Normalization makes outputs follow the points: shift moves t, scaling scales t and s."""
    torch.manual_seed(0)
    net = PriorPoseNet(TINY).eval()
    inputs, _ = make_batch(B=2)
    with torch.no_grad():
        a = net(inputs)
        b = net(inputs._replace(points=inputs.points + torch.tensor([0.5, -0.2, 2.0])))
        c = net(inputs._replace(points=inputs.points * 3.0))
    assert torch.allclose(b.translation, a.translation + torch.tensor([0.5, -0.2, 2.0]),
                          atol=1e-4)
    assert torch.allclose(b.rotation, a.rotation, atol=1e-4)
    assert torch.allclose(c.size, 3 * a.size, atol=1e-4)
    assert torch.allclose(c.translation, 3 * a.translation, atol=1e-4)


def test_state_dict_round_trip_gives_identical_outputs():
    torch.manual_seed(0)
    net = PriorPoseNet(TINY).eval()
    buf = io.BytesIO()
    torch.save(net.state_dict(), buf)
    buf.seek(0)
    torch.manual_seed(1)
    other = PriorPoseNet(ModelConfig.from_dict(TINY.to_dict())).eval()
    other.load_state_dict(torch.load(buf))
    inputs, _ = make_batch(B=2)
    with torch.no_grad():
        a, b = net(inputs), other(inputs)
    for k, x, y in zip(NetOutputs._fields, a, b):
        assert torch.equal(x, y), k


def test_config_from_dict_errors_list_valid_keys():
    with pytest.raises(ConfigError, match="d_model"):
        ModelConfig.from_dict({"d_modle": 3})
    with pytest.raises(ConfigError, match="seeded"):
        ModelConfig.from_dict({"fusion": "sparse"})
    with pytest.raises(ConfigError, match="joint"):
        TINY.replace(variant="both")
    assert ModelConfig.from_dict(PRESETS["cpu-small"].to_dict()) == PRESETS["cpu-small"]
    with pytest.raises(UnknownNameError, match="cpu-small"):
        get_preset("tiny")


def test_paper_defaults():
    c = PRESETS["paper"]
    assert (c.d_model, c.n_blocks, c.n_heads, c.n_obs_seeds, c.n_prior_seeds, c.knn_k) == (
        256, 6, 4, 96, 64, 32)
    assert (c.gamma, c.n_obs, c.n_prior, c.crop_size) == (0.2, 1024, 512, 224)


def test_missing_prior_and_wrong_prior_count():
    net = PriorPoseNet(TINY)
    inputs, _ = make_batch(B=1)
    with pytest.raises(InvalidInputError, match="prior"):
        net(inputs._replace(prior=None))
    with pytest.raises(InvalidInputError, match="32 prior points"):
        net(inputs._replace(prior=inputs.prior[:, :10]))


def test_inputs_are_checked_against_their_documented_shapes():
    """The boundary is typed: a dict, a wrong shape, a wrong dtype or a batch size that
    disagrees between fields is refused by name before any work."""
    net = PriorPoseNet(TINY)
    inputs, gt = make_batch(B=2)
    with pytest.raises(InvalidInputError, match="NetInputs"):
        net(inputs._asdict())
    with pytest.raises(ShapeError, match=r"crop_index must have shape \(B N\) with N=64"):
        net(inputs._replace(crop_index=inputs.crop_index[:, :10]))
    with pytest.raises(ShapeError, match=r"category_id must have shape \(B\) with B=2"):
        net(inputs._replace(category_id=torch.zeros(3, dtype=torch.long)))
    with pytest.raises(InvalidInputError, match="crop_index must have an int dtype, got torch.float32"):
        net(inputs._replace(crop_index=inputs.crop_index.float()))
    with pytest.raises(ShapeError, match="crop must have shape"):
        net(inputs._replace(crop=inputs.crop[:, :, :, :16]))
    out = net(inputs)
    loss = PriorPoseLoss()
    with pytest.raises(InvalidInputError, match=r"\(NetOutputs, Targets\)"):
        loss(out._asdict(), gt)
    with pytest.raises(ShapeError, match="nocs must have shape"):  # targets of other objects
        loss(out, gt._replace(nocs=gt.nocs[:, :10]))


def test_split_batch_is_the_one_place_a_batch_is_told_apart():
    inputs, gt = make_batch(B=2)
    batch = {**inputs._asdict(), **gt._asdict(), "handle_visible": torch.ones(2, dtype=torch.bool)}
    x, y = split_batch(batch)
    assert all(a is b for a, b in zip(x + y, inputs + gt))  # the same tensors, field by field
    with pytest.raises(InvalidInputError, match=r"lacks \['crop'\]"):
        split_batch({k: v for k, v in batch.items() if k != "crop"})
    x, y = split_batch({k: v for k, v in batch.items() if k not in ("prior", "model", "scale")})
    assert x.prior is None and y.model is None and torch.equal(y.norm_scale, gt.scale)


def test_image_encoder_registry_and_errors():
    from priorpose.errors import UnknownNameError
    from priorpose.plugin import get_components

    # one registry: the plugin registry, which the built-ins fill through the plugin hook
    assert {"cnn", "dinov2"} <= set(get_components().image_encoders.names())
    enc = build_image_encoder("cnn", {"out_channels": 5, "width": 8})
    assert enc(torch.rand(1, 3, 32, 32)).shape == (1, 5, 4, 4)
    with pytest.raises(ConfigError, match="out_channels"):
        build_image_encoder("cnn", {"channels": 5})
    with pytest.raises(UnknownNameError, match="image encoder 'resnet'.*cnn"):
        build_image_encoder("resnet")

    class Reg:
        def __init__(self):
            self.items = {}

        def register(self, name, factory, description=""):
            self.items[name] = (factory, description)

    reg = Reg()
    register_builtin_image_encoders(reg)
    assert set(reg.items) == {"cnn", "dinov2"}
    import inspect

    assert "out_channels" in inspect.signature(reg.items["cnn"][0]).parameters
    assert reg.items["cnn"][0](None, out_channels=3).out_channels == 3


def test_dinov2_without_transformers_is_a_config_error():
    try:
        import transformers  # noqa: F401
    except ImportError:
        with pytest.raises(ConfigError, match=r"priorpose\[dinov2\]"):
            build_image_encoder("dinov2", {"weights": "/nonexistent"})
    else:
        with pytest.raises(ConfigError, match="config.json"):
            build_image_encoder("dinov2", {"weights": "/nonexistent"})


def test_dinov2_tiny_random():
    pytest.importorskip("transformers")
    cfg = TINY.replace(image_encoder="dinov2", image_encoder_params={"config": dict(
        hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32,
        patch_size=8, image_size=32)})
    net = PriorPoseNet(cfg)
    inputs, _ = make_batch(B=1)
    out = net(inputs)
    assert out.nocs.shape == (1, 64, 3)
    assert not any(p.requires_grad for p in net.obs_tokens.image.parameters())


def test_tiny_model_overfits_a_few_objects():
    torch.manual_seed(0)
    net = PriorPoseNet(TINY)
    # two objects: with more, rotation regression sits longer on a "mean pose" plateau (~150
    # steps for two) before it separates the samples; see docs/method.md
    inputs, gt = make_batch(B=2, seed=3)
    loss_fn = PriorPoseLoss()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    first, last = None, None
    for _ in range(400):  # deterministic: passes at step ~315 here (no wall-clock cap)
        out = net(inputs)
        loss = loss_fn(out, gt)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = loss.item() if first is None else first
        last = loss.item()
        if last < first / 10:
            break
    assert last < first / 10, (first, last)
