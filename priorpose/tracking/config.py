"""The tracker's parameters (:class:`TrackerConfig`) and the ones it no longer has."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from priorpose.errors import ConfigError

__all__ = ["TrackerConfig", "REMOVED_PARAMETERS", "MOTIONS"]

#: The camera-motion models of :class:`TrackerConfig` (``motion``).
MOTIONS = ("scene", "static")

_FRESH = "the fresh network hypothesis of every `fresh_every`-th frame (fresh_weight, agree_deg)"
#: Parameters of the 2026-12 tracker (priorpose 0.9) that the filtering tracker removed, with
#: what replaced each: a config naming one gets a :class:`ConfigError` saying this.
REMOVED_PARAMETERS: dict[str, str] = {
    "min_iou": "a fixed association gate (box IoU >= 0.1, docs/tracking.md)",
    "max_centre_distance": "a fixed association gate (0.5 ||s||, docs/tracking.md)",
    "min_centre_distance_m": "a fixed association gate (3 cm, docs/tracking.md)",
    "search_width_deg": "the fresh hypothesis (a turn the registration misses is corrected "
                        "by it, not by a yaw search)",
    "n_hypotheses": "the two hypotheses per frame, prediction and fresh estimate",
    "icp_distances": "the estimator's align refiner's coarsest and finest distances",
    "measure_height": "always on (the size is filtered over the track)",
    "floor_pin": "always on",
    "shared_table": "always on",
    "min_score": "redetect_below",
    "max_score_drop": _FRESH,
    "score_momentum": _FRESH,
    "box_margin": "a fixed own-mask margin (10 % of the size + 1 cm)",
    "box_margin_m": "a fixed own-mask margin (10 % of the size + 1 cm)",
    "min_height_m": "the estimator's align refiner's min_height_m",
    "check_every": _FRESH,
    "check": _FRESH,
    "check_max_deg": "agree_deg",
    "check_count": _FRESH,
    "check_score_margin": _FRESH,
    "confirm_frames": _FRESH,
    "confirm_with": _FRESH,
    "vote_frames": _FRESH,
    "vote": _FRESH,
    "reclassify": "always on: the category is filtered over the track",
    "smoothing": "fresh_weight",
    "size": "always the track's (the size is filtered over the track)",
    "scene_max_residual_m": "a fixed camera-fit gate (2 cm)",
}


@dataclass(frozen=True)
class TrackerConfig:
    """The parameters of :class:`~priorpose.tracking.PoseTracker` (seven; docs/tracking.md
    says how each default was chosen, on validation sequences).

    Attributes:
        detect_every: without detections from the caller, the estimator's segmenter runs on
            every ``detect_every``-th frame (and on every frame while a track is missed or
            none is followed); between, a tracked object takes the pixels inside its
            predicted box. Why: the segmenter costs about as much as estimating two objects,
            and objects on a table rarely appear between two of its frames; a new object is
            found at most ``detect_every - 1`` frames late. 1: every frame.
        fresh_every: the network estimates each tracked object afresh on every
            ``fresh_every``-th frame of its track (the *fresh hypothesis*). Why: the fresh
            hypothesis is what keeps the track from drifting where the registration cannot
            see (a mug's body turning about its axis) and what catches a track gone wrong; it
            costs one network pass per object, more than the registration of the prediction,
            so running it on every fourth frame keeps the tracker about twice as fast as
            estimating every frame; a track gone wrong is corrected within this many frames
            (or at once where its shape score falls below ``redetect_below``). 1: every
            frame.
        fresh_weight: where the fresh hypothesis agrees with the prediction (``agree_deg``),
            the start of the frame's registration is the prediction moved this fraction of the
            way to the fresh hypothesis (rotation by slerp, translation linearly), a
            complementary filter: the registration corrects what the depth shows, the fresh
            hypotheses what it does not, averaged over about ``1 / fresh_weight`` of them.
            Why: 0 keeps the drift, 1 keeps the single-frame errors of the network (its
            jitter).
        agree_deg: the fresh hypothesis agrees with the prediction when their rotations are
            at most this far apart (degrees; the y axes for categories symmetric about y) and
            their centres at most ``0.25 ||s||`` (at least 2 cm). Where they disagree both
            are registered and the one with the higher shape score is the frame's pose.
            Why: a disagreement is a flip of the network or a track gone wrong, and averaging
            the two would be wrong either way; the shape score says which.
        redetect_below: a tracked object whose shape score (the ``align`` refiner's
            ``fit_score``, in ``[0, 1]`` for the default weights) falls below this is
            estimated again by the full estimator on its mask, and the better-scoring of the
            two is kept. Why: the last resort when neither hypothesis explains the depth
            (a wrong association, an occluded view).
        max_missed: a track looked for and not found on this many frames in a row is
            dropped; until then it keeps its id and its predicted pose and is associated
            again when it reappears. Why: short occlusions (a hand, another object) should
            not change an object's id; a longer absence is another object more often.
        motion: ``"scene"``: the camera's motion between frames is estimated from the
            tracked objects (they stand still on a table while the camera moves; an object
            that does not fit, one that was moved, is left out) and each prediction is the
            last pose moved by it; ``"static"``: the last pose. Both then follow the shift of
            the median of the object's observed points. Why: a camera turning round a table
            turns every object by the same angle, which a symmetric body's registration
            cannot see.
    """

    detect_every: int = 5
    fresh_every: int = 4
    fresh_weight: float = 0.5
    agree_deg: float = 15.0
    redetect_below: float = 0.1
    max_missed: int = 5
    motion: str = "scene"

    def __post_init__(self) -> None:
        for key in ("detect_every", "fresh_every", "max_missed"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"tracker {key} must be an integer >= 1, got {v!r}")
        fw = self.fresh_weight
        if isinstance(fw, bool) or not isinstance(fw, (int, float)) or not 0.0 <= fw <= 1.0:
            raise ConfigError(f"tracker fresh_weight must be in [0, 1], got {fw!r}")
        for key in ("agree_deg", "redetect_below"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                raise ConfigError(f"tracker {key} must be a number >= 0, got {v!r}")
        if self.motion not in MOTIONS:
            hint = (" (constant_velocity was removed: `scene` moves the predictions with the "
                    "camera)") if self.motion == "constant_velocity" else ""
            raise ConfigError(f"tracker motion {self.motion!r} is not valid{hint}. Valid: "
                              f"{list(MOTIONS)}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | TrackerConfig) -> TrackerConfig:
        """Validate a mapping of fields.

        Raises:
            ConfigError: a removed parameter (the message names what replaced it), an
                unknown key (the message lists the valid ones) or an invalid value.
        """
        if isinstance(d, TrackerConfig):
            return d
        if not isinstance(d, Mapping):
            raise ConfigError(f"a tracker config must be a mapping, got {type(d).__name__}")
        gone = [k for k in d if k in REMOVED_PARAMETERS]
        if gone:
            raise ConfigError("tracker parameter " + "; ".join(
                f"{k!r} was removed (replaced by {REMOVED_PARAMETERS[k]})" for k in gone)
                + f". Valid: {[f.name for f in dataclasses.fields(cls)]}")
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in d if k not in valid]
        if unknown:
            raise ConfigError(f"unknown tracker config key(s) {unknown}. Valid: {valid}")
        return cls(**d)
