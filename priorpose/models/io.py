"""What crosses the network boundary: :class:`NetInputs`, :class:`NetOutputs`, :class:`Targets`.

:class:`~priorpose.models.PriorPoseNet` takes :class:`NetInputs` and returns
:class:`NetOutputs`; :class:`~priorpose.losses.PriorPoseLoss` takes ``(NetOutputs, Targets)``;
a training batch (the collated dict items of
:class:`~priorpose.data.samples.ObjectSampleDataset`) becomes ``(NetInputs, Targets)`` in one
place, :func:`split_batch`, which the trainer calls. Ground truth never travels with the
network's inputs, and outputs never share a record with ground truth.

Convention: ``B`` objects; ``N`` observed points (``cfg.n_obs`` in training, any count >= the
first PointNet++ level at inference); ``M = cfg.n_prior`` prior and reconstruction points;
``P`` ground-truth model points; ``S`` the crop side (pixels). *Camera frame*: OpenCV (x right,
y down, z forward), metres. *NOCS*: the object's canonical frame, origin at the centre of its
tight box, in units of ``||s||`` (the box diagonal), so that ``p_cam = ||s|| R p_nocs + t``
(:mod:`priorpose.core.pose`). A field's name is also its key in a training batch.

The records are NamedTuples of tensors, so collation, ``pin_memory``, DDP, autocast, tracing
and ``torch.export`` pass through them; ``check()`` validates every field with
:func:`~priorpose.checks.check_shape`, binding ``B``, ``N``, ``M`` across the fields.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import torch

from priorpose.checks import check_shape
from priorpose.errors import InvalidInputError

__all__ = ["NetInputs", "NetOutputs", "Targets", "split_batch"]


class NetInputs(NamedTuple):
    """The network's inputs for ``B`` objects.

    Attributes:
        points: ``(B, N, 3)`` float, observed points, camera frame (m).
        crop: ``(B, 3, S, S)`` float in [0, 1], the RGB crop around the object.
        crop_index: ``(B, N)`` int64, ``row * S + col`` of each point's pixel in the crop.
        category_id: ``(B,)`` int64, index into ``cfg.categories``.
        prior: ``(B, M, 3)`` float, the category prior (NOCS); None for the ``noprior``
            variant, which does not read it.
    """

    points: torch.Tensor
    crop: torch.Tensor
    crop_index: torch.Tensor
    category_id: torch.Tensor
    prior: torch.Tensor | None = None

    def check(self, dims: dict[str, int] | None = None) -> dict[str, int]:
        """Raise :class:`~priorpose.errors.ShapeError` (or ``InvalidInputError`` for a dtype)
        unless every field has the documented shape; returns the bound sizes (``B``, ``N``,
        ``S``, ``M``), updating ``dims`` when given."""
        d = {} if dims is None else dims
        check_shape(self.points, "B N 3", name="points", dims=d, dtype="float")
        check_shape(self.crop, "B 3 S S", name="crop", dims=d, dtype="float")
        check_shape(self.crop_index, "B N", name="crop_index", dims=d, dtype="int")
        check_shape(self.category_id, "B", name="category_id", dims=d, dtype="int")
        if self.prior is not None:
            check_shape(self.prior, "B M 3", name="prior", dims=d, dtype="float")
        return d

    def to(self, device: torch.device | str) -> NetInputs:
        """The same inputs on ``device``."""
        return NetInputs(*(None if v is None else v.to(device) for v in self))


class NetOutputs(NamedTuple):
    """The network's outputs for ``B`` objects (:meth:`PriorPoseNet.forward`).

    Attributes:
        nocs: ``(B, N, 3)`` predicted NOCS of the observed points.
        reliability: ``(B, N)`` in [0, 1], each point's predicted NOCS reliability.
        model: ``(B, M, 3)`` the reconstructed canonical instance (NOCS): the prior deformed
            to this object; None for the ``noprior`` variant.
        rotation: ``(B, 3, 3)`` R, NOCS frame to camera frame.
        translation: ``(B, 3)`` t, camera frame (m): where the NOCS origin is.
        size: ``(B, 3)`` s, metric extents of the tight box along canonical x, y, z (m).
    """

    nocs: torch.Tensor
    reliability: torch.Tensor
    model: torch.Tensor | None
    rotation: torch.Tensor
    translation: torch.Tensor
    size: torch.Tensor

    def check(self, dims: dict[str, int] | None = None) -> dict[str, int]:
        """As :meth:`NetInputs.check` (pass the inputs' ``dims`` to bind ``B``, ``N``, ``M``
        to theirs)."""
        d = {} if dims is None else dims
        check_shape(self.nocs, "B N 3", name="nocs", dims=d, dtype="float")
        check_shape(self.reliability, "B N", name="reliability", dims=d, dtype="float")
        if self.model is not None:
            check_shape(self.model, "B M 3", name="model", dims=d, dtype="float")
        check_shape(self.rotation, "B 3 3", name="rotation", dims=d, dtype="float")
        check_shape(self.translation, "B 3", name="translation", dims=d, dtype="float")
        check_shape(self.size, "B 3", name="size", dims=d, dtype="float")
        return d


class Targets(NamedTuple):
    """Ground truth of ``B`` training objects, what the loss compares :class:`NetOutputs` to.

    Attributes:
        rotation: ``(B, 3, 3)`` R_gt, NOCS frame to camera frame (for a y-symmetric object,
            the dataset's canonical representative about y).
        translation: ``(B, 3)`` t_gt, camera frame (m).
        size: ``(B, 3)`` s_gt, tight-box extents (m).
        nocs: ``(B, N, 3)`` the observed points' NOCS coordinates.
        sym: ``(B,)`` int64, 0 (no symmetry) or 1 (continuous about the canonical y axis).
        points: ``(B, N, 3)`` the observed points (camera frame, m) the network was given:
            ``L_cam`` compares the posed reconstruction to them.
        model: ``(B, P, 3)`` the ground-truth canonical instance (NOCS), needed by the
            reconstruction and consistency terms; None when a dataset has no models.
        scale: ``(B,)`` ``||s_gt||``, the label's NOCS-to-metre factor; None takes
            ``size.norm(-1)``.
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    size: torch.Tensor
    nocs: torch.Tensor
    sym: torch.Tensor
    points: torch.Tensor
    model: torch.Tensor | None = None
    scale: torch.Tensor | None = None

    def check(self, dims: dict[str, int] | None = None) -> dict[str, int]:
        """As :meth:`NetInputs.check` (``P`` is bound by ``model``)."""
        d = {} if dims is None else dims
        check_shape(self.rotation, "B 3 3", name="rotation", dims=d, dtype="float")
        check_shape(self.translation, "B 3", name="translation", dims=d, dtype="float")
        check_shape(self.size, "B 3", name="size", dims=d, dtype="float")
        check_shape(self.nocs, "B N 3", name="nocs", dims=d, dtype="float")
        check_shape(self.sym, "B", name="sym", dims=d, dtype="int")
        check_shape(self.points, "B N 3", name="points", dims=d, dtype="float")
        if self.model is not None:
            check_shape(self.model, "B P 3", name="model", dims=d, dtype="float")
        if self.scale is not None:
            check_shape(self.scale, "B", name="scale", dims=d, dtype="float")
        return d

    @property
    def norm_scale(self) -> torch.Tensor:
        """``(B,)``: :attr:`scale`, or ``||size||`` when the batch has none."""
        return self.scale if self.scale is not None else self.size.norm(dim=-1)


def _required(record: type) -> list[str]:
    return [f for f in record._fields if f not in record._field_defaults]  # type: ignore[attr-defined]


def split_batch(batch: Mapping[str, Any]) -> tuple[NetInputs, Targets]:
    """A training batch (a dict of collated tensors, keys = the field names of both records)
    as the network's inputs and the loss's ground truth: the one place they are told apart.

    Keys of neither record (``handle_visible``, ...) are left out; ``points`` goes to both
    (the network's input, and ``L_cam``'s observation).

    Raises:
        InvalidInputError: a required key is missing (the message lists the batch's keys).

    >>> b = {"points": torch.zeros(2, 4, 3), "crop": torch.zeros(2, 3, 8, 8),
    ...      "crop_index": torch.zeros(2, 4, dtype=torch.long),
    ...      "category_id": torch.zeros(2, dtype=torch.long),
    ...      "rotation": torch.eye(3).expand(2, 3, 3), "translation": torch.zeros(2, 3),
    ...      "size": torch.ones(2, 3), "nocs": torch.zeros(2, 4, 3),
    ...      "sym": torch.zeros(2, dtype=torch.long)}
    >>> inputs, targets = split_batch(b)
    >>> inputs.prior is None, targets.points is inputs.points
    (True, True)
    """
    missing = [k for k in dict.fromkeys(_required(NetInputs) + _required(Targets))
               if k not in batch]
    if missing:
        raise InvalidInputError(f"training batch lacks {missing}; it has {sorted(batch)}")
    inputs = NetInputs(**{k: batch[k] for k in NetInputs._fields if k in batch})
    targets = Targets(**{k: batch[k] for k in Targets._fields if k in batch})
    return inputs, targets
