"""The weighted training objective of PriorPose (paper Eq. total loss) with per-term toggles."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from priorpose.checks import dataclass_from_dict
from priorpose.errors import InvalidInputError
from priorpose.losses.chamfer import chamfer_squared
from priorpose.losses.consistency import camera_consistency, canonical_consistency
from priorpose.losses.nocs import nocs_loss
from priorpose.losses.pose import pose_loss
from priorpose.models.io import NetOutputs, Targets

__all__ = ["LossConfig", "PriorPoseLoss", "LOSS_KEYS"]

#: the keys of the dict :class:`PriorPoseLoss` returns, always all present
LOSS_KEYS = ("nocs", "reliability", "rotation", "translation", "size", "pose", "rec", "can", "cam",
             "total")


@dataclass(frozen=True)
class LossConfig:
    """Weights, thresholds and toggles of the objective.

    Attributes:
        w_nocs: ``lambda_1`` on the reliability-weighted NOCS term.
        w_reliability: weight of the reliability calibration (BCE to ``exp(-e / tau_rel)``).
        w_pose: ``lambda_2`` on the pose term.
        w_rotation, w_translation, w_size: ``lambda_R``, ``lambda_t``, ``lambda_s`` inside it.
        w_rec, w_can, w_cam: ``lambda_3..5``.
        use_rec, use_can, use_cam: toggles (a disabled term is reported as 0).
        nocs_beta: Smooth-L1 transition (NOCS units).
        tau_rel: error scale of the reliability target (NOCS units).
        tau_can: canonical filter threshold (NOCS units).
        tau_cam: camera filter threshold (m).
        cam_normalize: measure ``L_cam`` in NOCS units (divide by ``||s_gt||``).
    """

    w_nocs: float = 1.0
    w_reliability: float = 0.1
    w_pose: float = 1.0
    w_rotation: float = 1.0
    w_translation: float = 1.0
    w_size: float = 1.0
    w_rec: float = 5.0
    w_can: float = 5.0
    w_cam: float = 5.0
    use_rec: bool = True
    use_can: bool = True
    use_cam: bool = True
    nocs_beta: float = 0.1
    tau_rel: float = 0.05
    tau_can: float = 0.05
    tau_cam: float = 0.02
    cam_normalize: bool = True

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LossConfig:
        """Build from a plain dict; unknown keys raise :class:`ConfigError` listing the valid
        (:func:`~priorpose.checks.dataclass_from_dict`)."""
        return dataclass_from_dict(cls, d, where="loss config")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class PriorPoseLoss(nn.Module):
    """``forward(outputs, targets) -> dict`` of named scalar tensors (:data:`LOSS_KEYS`).

    ``outputs`` is what :class:`~priorpose.models.PriorPoseNet` returns
    (:class:`~priorpose.models.io.NetOutputs`, with ``model`` None for the ``noprior``
    variant, which disables rec/can/cam); ``targets`` the batch's ground truth
    (:class:`~priorpose.models.io.Targets`, including the observed ``points`` that ``L_cam``
    compares to). Both are checked against their documented shapes, with ``B`` and ``N``
    bound across them.
    """

    def __init__(self, cfg: LossConfig | None = None):
        super().__init__()
        self.cfg = cfg or LossConfig()

    def forward(self, outputs: NetOutputs, targets: Targets) -> dict[str, torch.Tensor]:
        c = self.cfg
        if not isinstance(outputs, NetOutputs) or not isinstance(targets, Targets):
            raise InvalidInputError(
                f"PriorPoseLoss takes (NetOutputs, Targets) (priorpose.models.io), got "
                f"({type(outputs).__name__}, {type(targets).__name__})")
        targets.check(outputs.check())
        pred, gt = outputs, targets
        n = nocs_loss(pred.nocs, gt.nocs, pred.reliability, c.nocs_beta, c.tau_rel)
        p = pose_loss(pred.rotation, pred.translation, pred.size, gt.rotation, gt.translation,
                      gt.size, gt.sym)
        pose = c.w_rotation * p.rotation + c.w_translation * p.translation + c.w_size * p.size
        zero = pred.nocs.new_zeros(())
        rec = can = cam = zero
        model = pred.model
        if model is not None and (c.use_rec or c.use_can or c.use_cam):
            if gt.model is None:
                raise InvalidInputError("targets.model is None; the rec/can/cam terms need the "
                                        "ground-truth model (or turn them off: loss.use_rec, "
                                        "use_can, use_cam)")
            if c.use_rec:
                rec = chamfer_squared(model, gt.model)
            if c.use_can:
                can = canonical_consistency(pred.nocs, model, gt.model, c.tau_can)
            if c.use_cam:
                cam = camera_consistency(gt.points, model, pred.rotation, pred.translation,
                                         pred.size, gt.rotation, gt.translation, gt.norm_scale,
                                         gt.model, c.tau_cam, c.cam_normalize)
        total = (c.w_nocs * n.nocs + c.w_reliability * n.reliability + c.w_pose * pose
                 + c.w_rec * rec + c.w_can * can + c.w_cam * cam)
        return {"nocs": n.nocs, "reliability": n.reliability, "rotation": p.rotation,
                "translation": p.translation, "size": p.size, "pose": pose, "rec": rec,
                "can": can, "cam": cam, "total": total}
