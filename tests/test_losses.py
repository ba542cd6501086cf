import math

import pytest
import torch

from priorpose.errors import ConfigError, InvalidInputError
from priorpose.losses import (
    LOSS_KEYS,
    LossConfig,
    PriorPoseLoss,
    camera_consistency,
    canonical_consistency,
    chamfer_squared,
    nocs_loss,
    one_sided_chamfer,
    pose_loss,
    symmetric_rotation_distance,
)
from priorpose.losses.chamfer import chamfer_squared_reference, one_sided_chamfer_reference
from priorpose.losses.pose import symmetric_rotation_distance_reference
from tests.test_model_helpers import random_rotation


def Ry(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)


def test_nocs_loss_hand_value():
    pred = torch.tensor([[[0.0, 0, 0], [0.3, 0, 0]]])
    r = torch.tensor([[0.5, 0.25]])
    out = nocs_loss(pred, torch.zeros_like(pred), r, beta=0.1, tau=0.05, eps=0.0)
    # e = (0, (0.3 - 0.05) / 3); w = r / mean r = (4/3, 2/3); L = (2/3 * 1/12) / 2 = 1/36
    assert out.nocs.item() == pytest.approx(1 / 36, rel=1e-6)
    t = math.exp(-(0.25 / 3) / 0.05)
    bce = (math.log(2) - (t * math.log(0.25) + (1 - t) * math.log(0.75))) / 2
    assert out.reliability.item() == pytest.approx(bce, rel=1e-5)


def test_nocs_weights_are_stop_gradient():
    pred = torch.tensor([[[0.0, 0, 0], [0.3, 0, 0]]], requires_grad=True)
    r = torch.tensor([[0.5, 0.25]], requires_grad=True)
    nocs_loss(pred, torch.zeros_like(pred), r).nocs.backward()
    assert r.grad is None or r.grad.abs().max() == 0


def test_pose_loss_hand_values():
    R_gt = Ry(math.pi / 3)[None]
    I = torch.eye(3, dtype=torch.float64)[None]
    t, t_gt = torch.tensor([[0.3, 0.4, 1.0]]), torch.tensor([[0.0, 0.0, 1.0]])
    s, s_gt = torch.tensor([[0.1, 0.2, 0.2]]), torch.zeros(1, 3)
    none = pose_loss(I, t, s, R_gt, t_gt, s_gt, torch.tensor([0]))
    assert none.rotation.item() == pytest.approx(math.sqrt(2), abs=1e-6)  # sqrt(6 - 2*2)
    assert none.translation.item() == pytest.approx(0.5)
    assert none.size.item() == pytest.approx(0.3)
    sym = pose_loss(I, t, s, R_gt, t_gt, s_gt, torch.tensor([1]))
    assert sym.rotation.item() == pytest.approx(0.0, abs=1e-3)


def test_symmetric_rotation_loss_is_invariant_to_gt_y_rotation():
    g = torch.Generator().manual_seed(0)
    R, R_gt = random_rotation(5, g).double(), random_rotation(5, g).double()
    sym1, sym0 = torch.ones(5, dtype=torch.long), torch.zeros(5, dtype=torch.long)
    base = symmetric_rotation_distance(R, R_gt, sym1)
    for a in (0.3, 1.7, 4.0):
        turned = R_gt @ Ry(a)
        assert torch.allclose(symmetric_rotation_distance(R, turned, sym1), base, atol=1e-6)
        assert not torch.allclose(symmetric_rotation_distance(R, turned, sym0),
                                  symmetric_rotation_distance(R, R_gt, sym0))
    ref = symmetric_rotation_distance_reference(R, R_gt, sym1)
    assert torch.allclose(base, ref, atol=1e-4)
    mixed = torch.tensor([0, 1, 0, 1, 1])
    assert torch.allclose(symmetric_rotation_distance(R, R_gt, mixed),
                          symmetric_rotation_distance_reference(R, R_gt, mixed), atol=1e-4)


def test_sym_values_are_checked():
    with pytest.raises(InvalidInputError):
        symmetric_rotation_distance(torch.eye(3)[None], torch.eye(3)[None], torch.tensor([2]))


def test_chamfer_hand_values_and_reference():
    a = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]])
    assert chamfer_squared(a, torch.zeros(1, 1, 3)).item() == pytest.approx(0.5)
    g = torch.Generator().manual_seed(0)
    x, y = torch.rand(2, 9, 3, generator=g), torch.rand(2, 7, 3, generator=g)
    assert torch.allclose(chamfer_squared(x, y), chamfer_squared_reference(x, y), atol=1e-6)
    mask = torch.rand(2, 9, generator=g) > 0.5
    mask[1] = False
    assert torch.allclose(one_sided_chamfer(x, y, mask), one_sided_chamfer_reference(x, y, mask),
                          atol=1e-6)
    assert one_sided_chamfer(x, y, torch.zeros(2, 9, dtype=torch.bool)).item() == 0.0


def test_canonical_consistency_hand_value():
    nocs = torch.tensor([[[0.0, 0, 0], [0.5, 0, 0]]])
    out = canonical_consistency(nocs, torch.tensor([[[0.0, 0, 0.2]]]), torch.zeros(1, 1, 3), 0.1)
    assert out.item() == pytest.approx(0.04)  # only the first point passes the filter


def test_camera_consistency_hand_value():
    I, z = torch.eye(3)[None], torch.zeros(1, 3)
    points = torch.tensor([[[0.0, 0, 0.01], [0, 0, 1.0]]])
    args = dict(model=torch.tensor([[[0.0, 0, 0.1]]]), R=I, t=z, size=torch.tensor([[2.0, 0, 0]]),
                R_gt=I, t_gt=z, scale_gt=torch.tensor([2.0]), model_gt=torch.zeros(1, 1, 3),
                tau_cam=0.02)
    # kept: the first point; posed model point at z = 2 * 0.1 = 0.2 -> (0.19)^2 m^2
    assert camera_consistency(points, normalize=False, **args).item() == pytest.approx(0.0361)
    assert camera_consistency(points, normalize=True, **args).item() == pytest.approx(0.0361 / 4)


def _pred_from_gt(gt):
    from priorpose.models import NetOutputs

    return NetOutputs(nocs=gt.nocs + 0.01, reliability=torch.full(gt.nocs.shape[:2], 0.9),
                      model=gt.model[:, :32] + 0.01, rotation=gt.rotation,
                      translation=gt.translation, size=gt.size)


def test_total_loss_keys_and_weighting():
    from tests.test_model_helpers import make_batch

    _, gt = make_batch()
    pred = _pred_from_gt(gt)
    cfg = LossConfig(w_rec=2.0, w_can=3.0, w_cam=4.0)
    out = PriorPoseLoss(cfg)(pred, gt)
    assert set(out) == set(LOSS_KEYS)
    want = (out["nocs"] + 0.1 * out["reliability"] + out["pose"] + 2 * out["rec"] + 3 * out["can"]
            + 4 * out["cam"])
    assert torch.allclose(out["total"], want)
    assert out["rec"] > 0 and out["can"] > 0 and out["cam"] > 0
    off = PriorPoseLoss(LossConfig(use_rec=False, use_can=False, use_cam=False))(pred, gt)
    assert off["rec"] == 0 and off["can"] == 0 and off["cam"] == 0
    none = PriorPoseLoss()(pred._replace(model=None), gt)  # the noprior variant
    assert set(none) == set(LOSS_KEYS) and none["rec"] == 0


def test_loss_config_rejects_unknown_keys():
    with pytest.raises(ConfigError, match="w_nocs"):
        LossConfig.from_dict({"w_nocz": 1.0})


def test_chamfer_gradients_equal_those_of_the_min_over_the_distance_block():
    """Neighbours found without gradient give the gradient of min_j |a - b_j|^2 itself."""
    from priorpose.losses.chamfer import chamfer_squared, nearest_dist2
    from priorpose.models.ops import square_distance

    g = torch.Generator().manual_seed(3)
    a = torch.rand(3, 50, 3, generator=g, dtype=torch.float64, requires_grad=True)
    b = torch.rand(3, 70, 3, generator=g, dtype=torch.float64, requires_grad=True)
    d = square_distance(a, b)
    ref = (d.amin(-1).mean(-1) + d.amin(-2).mean(-1)).mean()
    ga, gb = torch.autograd.grad(ref, (a, b))
    got = chamfer_squared(a, b)
    ha, hb = torch.autograd.grad(got, (a, b))
    torch.testing.assert_close(got, ref)
    torch.testing.assert_close(ha, ga)
    torch.testing.assert_close(hb, gb)
    one = nearest_dist2(a, b).sum()
    torch.testing.assert_close(torch.autograd.grad(one, a)[0],
                               torch.autograd.grad(square_distance(a, b).amin(-1).sum(), a)[0])
