"""The stable entry point: ``PoseEstimator.from_config(...).predict(frame, detections)``."""

from __future__ import annotations

import dataclasses
import time
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.backends.base import Backend, Classifier, ObservationBatch, Refiner, Segmenter
from priorpose.core.detection import Detection
from priorpose.core.frame import RGBDFrame
from priorpose.core.pose import ObjectPose, PoseStatus
from priorpose.core.prior import CategoryPrior, load_default_priors
from priorpose.errors import ConfigError, InvalidInputError, UnknownCategoryError
from priorpose.estimator.config import EstimatorConfig, load_config
from priorpose.observation import ObjectObservation, ObservationSpec, extract_observation
from priorpose.plugin.manager import Components, get_components
from priorpose.plugin.registry import BuildContext

__all__ = ["PoseEstimator"]


def _load_priors(spec: str, categories: Sequence[str] | None) -> dict[str, CategoryPrior]:
    priors = load_default_priors() if spec == "default" else CategoryPrior.load_all(Path(spec))
    if categories is not None:
        missing = [c for c in categories if c not in priors]
        if missing:
            raise UnknownCategoryError("category", missing[0], priors)
        priors = {c: priors[c] for c in categories}
    return priors


class PoseEstimator:
    """Category-level pose estimation for the objects of RGB-D frames.

    Build it with :meth:`from_config`; call :meth:`predict` per frame. Stages: an optional
    segmenter (when no detections are given), an optional classifier (for detections without
    a category), the backend (all objects of a frame in one batch), an optional refiner.
    """

    def __init__(
        self,
        config: EstimatorConfig,
        backend: Backend,
        priors: Mapping[str, CategoryPrior],
        segmenter: Segmenter | None = None,
        classifier: Classifier | None = None,
        refiner: Refiner | None = None,
    ):
        self.config = config
        self.backend = backend
        self.priors = dict(priors)
        self.segmenter = segmenter
        self.classifier = classifier
        self.refiner = refiner
        self.observation = _observation(backend, config)

    @property
    def n_points(self) -> int:
        """``observation.n_points``."""
        return self.observation.n_points

    @property
    def crop_size(self) -> int:
        """``observation.crop_size``."""
        return self.observation.crop_size

    @classmethod
    def from_config(
        cls,
        cfg: str | Path | Mapping[str, Any] | EstimatorConfig | None = None,
        components: Components | None = None,
        **overrides: Any,
    ) -> PoseEstimator:
        """Build an estimator.

        Args:
            cfg: a YAML/TOML path, a dict, a preset name (see
                :func:`~priorpose.estimator.config.available_presets`), or None for ``default``.
            components: registries to build from (default: the process-wide plugin registries).
            **overrides: top-level config keys that replace the config's values, e.g.
                ``device="cuda"`` or ``checkpoint="run/last.safetensors"``; a dotted key sets
                one parameter of a section, keeping the rest:
                ``**{"refine.registration": "upright"}``.

        Raises:
            ConfigError: malformed config or unknown keys (the message lists the valid ones).
            UnknownBackendError: the backend/segmenter/classifier/refiner is not registered.
        """
        config = load_config(cfg, **overrides)
        if config.model is not None and config.checkpoint is None:
            from priorpose.models.registry import get_model

            record = get_model(config.model)
            if record.weights is not None:  # else the backend says it needs weights
                weights = record.weights.verified_path(record.name)
                config = dataclasses.replace(config, checkpoint=str(weights))
        comps = components or get_components()
        priors = _load_priors(config.priors, config.categories)
        for cat, rng in (config.size_ranges or {}).items():
            if cat not in priors:
                raise UnknownCategoryError("size_ranges category", cat, priors)
            priors[cat] = dataclasses.replace(priors[cat], size_range_m=rng)
        ctx = BuildContext(
            priors=priors,
            checkpoint=Path(config.checkpoint) if config.checkpoint else None,
            device=config.device,
            seed=config.seed,
            observation=config.observation,
            model=config.model,
        )
        backend = comps.backends.build(config.backend.name, config.backend.params, ctx)
        stage_ctx = BuildContext(priors=priors, device=config.device, seed=config.seed,
                                 observation=_observation(backend, config), model=config.model)

        def build(reg, comp):
            return None if comp is None else reg.build(comp.name, comp.params, stage_ctx)

        return cls(
            config,
            backend,
            priors,
            segmenter=build(comps.segmenters, config.segmenter),
            classifier=build(comps.classifiers, config.classifier),
            refiner=build(comps.refiners, config.refine),
        )

    @property
    def categories(self) -> list[str]:
        """The categories this estimator has priors for."""
        return sorted(self.priors)

    def describe(self) -> dict[str, Any]:
        """What produced this estimator's poses, as JSON-ready data (``poses.json``).

        Returns:
            ``{"priorpose_version", "model", "backend", "refine", "segmenter", "classifier",
            "config"}``: ``model`` is the checkpoint's ``name``, ``sha256`` (its version),
            training ``step`` and ``model`` (the registry name from its header, or the
            configured ``model`` whose released weights it is;
            :func:`~priorpose.train.checkpoint.checkpoint_info`), or just the backend's name
            for a backend without weights; ``config`` where the config came from (a preset, a
            file).
        """
        from priorpose import __version__

        cfg = self.config
        model: dict[str, Any] = {"name": cfg.backend.name}
        if cfg.checkpoint:
            from priorpose.train.checkpoint import checkpoint_info

            model = checkpoint_info(cfg.checkpoint)
            if model.get("model") is None and cfg.model is not None:
                from priorpose.models.registry import get_model

                weights = get_model(cfg.model).weights
                if weights is not None and weights.sha256 == model["sha256"]:
                    model["model"] = cfg.model
        return {
            "priorpose_version": __version__,
            "model": model,
            "backend": cfg.backend.to_dict(),
            "refine": None if cfg.refine is None else cfg.refine.to_dict(),
            "segmenter": None if cfg.segmenter is None else cfg.segmenter.name,
            "classifier": None if cfg.classifier is None else cfg.classifier.name,
            "config": cfg.source,
        }

    def observe(self, frame: RGBDFrame, det: Detection) -> ObjectObservation | None:
        """The observation :meth:`predict` gives the backend for ``det`` (its points, crop and
        pixel indices at the backend's sizes), or None with too few valid depth pixels."""
        # seeded by the mask itself, not by its place in the list: an object's points (and so
        # its pose) do not change when other detections are added, removed or reordered
        key = zlib.crc32(np.packbits(np.asarray(det.mask, dtype=bool)).tobytes())
        rng = np.random.default_rng([self.config.seed, key])
        spec = self.observation
        return extract_observation(frame.color, frame.depth, frame.intrinsics, det.mask,
                                   n_points=spec.n_points, crop_size=spec.crop_size, rng=rng,
                                   min_points=self.config.min_points,
                                   outlier_factor=spec.outlier_factor)

    def predict(self, frame: RGBDFrame, detections: Sequence[Detection] | None = None
                ) -> list[ObjectPose]:
        """Estimate one :class:`ObjectPose` per detection, in order.

        Args:
            frame: the RGB-D frame.
            detections: object masks with categories. None runs the configured segmenter
                (and the classifier for detections without a category).

        Returns:
            One pose per detection. Objects that cannot be estimated (too few depth points,
            unknown category, backend failure) get a non-ok status with a message; they never
            affect the other objects.
        """
        if not isinstance(frame, RGBDFrame):
            raise InvalidInputError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
        if detections is None:
            if self.segmenter is None:
                raise InvalidInputError(
                    "predict() got no detections and the config has no segmenter; pass "
                    "detections or set `segmenter: tabletop`"
                )
            detections = self.segmenter.segment(frame)
        detections = _checked_detections(frame, detections)

        results: list[ObjectPose | None] = [None] * len(detections)
        observations: dict[int, ObjectObservation] = {}
        for i, det in enumerate(detections):
            if not det.mask.any():
                results[i] = ObjectPose.failure(det.category, PoseStatus.EMPTY_MASK,
                                                "the mask is empty", det.score)
                continue
            obs = self.observe(frame, det)
            if obs is None:
                n = int((det.mask & frame.valid_depth).sum())
                results[i] = ObjectPose.failure(
                    det.category, PoseStatus.TOO_FEW_POINTS,
                    f"{n} valid depth pixels in the mask, need {self.config.min_points}", det.score)
                continue
            observations[i] = obs

        failed: dict[int, ObjectPose] = {}
        detections, _ = self._classify(frame, detections, observations, failed)

        todo: list[int] = []
        for i in sorted(observations):
            if i in failed:
                results[i] = failed[i]
                continue
            cat = detections[i].category
            if cat not in self.priors:
                results[i] = ObjectPose.failure(
                    cat, PoseStatus.UNKNOWN_CATEGORY,
                    f"category {cat!r} has no prior. Available: {self.categories}",
                    detections[i].score)
            else:
                todo.append(i)
        if todo:
            batch = ObservationBatch(
                frame,
                [detections[i] for i in todo],
                [observations[i] for i in todo],
                [detections[i].category for i in todo],  # type: ignore[misc]
                [self.priors[detections[i].category] for i in todo],  # type: ignore[index]
            )
            for i, pose in zip(todo, self._estimate(batch)):
                results[i] = pose
        assert all(r is not None for r in results)
        return results  # type: ignore[return-value]

    def _classify(self, frame: RGBDFrame, detections: list[Detection],
                  observations: dict[int, ObjectObservation],
                  failed: dict[int, ObjectPose]) -> tuple[list[Detection], dict[int, float]]:
        """Categories for the detections without one (their scores times the classifier's)
        and ``{index: the classifier's score}`` of those; a classifier failure goes to
        ``failed``."""
        unlabeled = [i for i in sorted(observations) if detections[i].category is None]
        if not unlabeled:
            return detections, {}
        if self.classifier is None:
            raise ConfigError(
                f"{len(unlabeled)} detection(s) have no category and the config has no "
                "classifier; pass Detection(mask, category=...) or set `classifier: learned` "
                "(the trained category classifier)"
            )
        placeholder = self.categories[0]
        batch = ObservationBatch(frame, [detections[i] for i in unlabeled],
                                 [observations[i] for i in unlabeled],
                                 [placeholder] * len(unlabeled),
                                 [self.priors[placeholder]] * len(unlabeled))
        try:
            labels = list(self.classifier.classify(batch))
            if len(labels) != len(unlabeled):
                raise RuntimeError(f"returned {len(labels)} labels for {len(unlabeled)} objects")
            out, scores = list(detections), {}
            for i, (cat, score) in zip(unlabeled, labels):
                if not isinstance(cat, str) or not np.isfinite(float(score)):
                    raise RuntimeError(f"returned the label {(cat, score)!r}")
                out[i] = detections[i].with_category(cat, detections[i].score * float(score))
                scores[i] = float(score)
        except Exception as e:
            # the unlabeled objects cannot be estimated; the labeled ones are unaffected
            why = f"classifier {type(self.classifier).__name__} failed: {type(e).__name__}: {e}"
            for i in unlabeled:
                failed[i] = ObjectPose.failure(None, PoseStatus.BACKEND_FAILED, why,
                                               detections[i].score)
            return detections, {}
        return out, scores

    def classify(self, frame: RGBDFrame, detections: Sequence[Detection],
                 observations: Sequence[ObjectObservation | None] | None = None,
                 ) -> list[tuple[Detection, float | None]]:
        """The detections as :meth:`predict` labels them: ``(detection, classifier score)``
        per detection, in order; a detection with a category, one with too few depth points
        or a classifier failure is returned as it is with score None. ``observations``: the
        detections' :meth:`observe` results where the caller has them (None: made here).

        Raises:
            InvalidInputError: ``frame`` is not an RGBDFrame or a detection is malformed.
            ConfigError: a detection without a category has enough depth points to be
                classified and the estimator has no classifier.
        """
        if not isinstance(frame, RGBDFrame):
            raise InvalidInputError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
        dets = _checked_detections(frame, detections)
        if observations is not None and len(observations) != len(dets):
            raise InvalidInputError(f"classify got {len(observations)} observations for "
                                    f"{len(dets)} detections")
        obs = {i: o for i, d in enumerate(dets) if d.category is None and d.mask.any()
               and (o := self.observe(frame, d) if observations is None
                    else observations[i]) is not None}
        labeled, scores = self._classify(frame, dets, obs, {})
        return [(d, scores.get(i)) for i, d in enumerate(labeled)]

    def _run_backend(self, batch: ObservationBatch) -> list[ObjectPose]:
        poses = list(self.backend.estimate(batch))
        if len(poses) != len(batch):
            raise RuntimeError(f"backend returned {len(poses)} poses for {len(batch)} objects")
        return [_checked(p, batch.categories[j], batch.detections[j].score,
                         f"backend {self.backend.name!r}") for j, p in enumerate(poses)]

    def _estimate(self, batch: ObservationBatch) -> list[ObjectPose]:
        t0 = time.perf_counter()
        try:
            poses = self._run_backend(batch)
        except Exception:
            # Isolate the object that breaks the backend: estimate one by one.
            poses = []
            for j in range(len(batch)):
                try:
                    poses.extend(self._run_backend(batch.subset([j])))
                except Exception as e:
                    poses.append(ObjectPose.failure(
                        batch.categories[j], PoseStatus.BACKEND_FAILED,
                        f"backend {self.backend.name!r} failed: {type(e).__name__}: {e}",
                        batch.detections[j].score))
        ms = (time.perf_counter() - t0) * 1e3 / max(len(batch), 1)
        poses = [p.replace(extras={**p.extras, "backend_ms": ms}) if p.ok else p for p in poses]
        if self.refiner is not None:
            ok = [j for j, p in enumerate(poses) if p.ok]
            if ok:
                self._refine(batch, poses, ok)
        return [_plausible(p, batch.priors[j]) for j, p in enumerate(poses)]

    def _refine(self, batch: ObservationBatch, poses: list[ObjectPose], ok: list[int]) -> None:
        """Refine ``poses[j]`` for ``j`` in ``ok`` in place of the list.

        The refiner gets copies: an object whose refinement raises, or returns something
        that is not a valid pose, keeps its unrefined pose with the reason in
        ``extras["refine_error"]``; the other objects keep their refinements.
        """
        name = type(self.refiner).__name__

        def keep(j: int, why: str) -> None:
            poses[j] = poses[j].replace(extras={**poses[j].extras, "refine_error": why})

        try:
            refined = list(self.refiner.refine(batch.subset(ok), [poses[j].copy() for j in ok]))
            if len(refined) != len(ok):
                raise RuntimeError(f"returned {len(refined)} poses for {len(ok)} objects")
        except Exception as e:
            if len(ok) > 1:  # find the object that breaks it
                for j in ok:
                    self._refine(batch, poses, [j])
                return
            keep(ok[0], f"refiner {name} failed: {type(e).__name__}: {e}")
            return
        for j, p in zip(ok, refined):
            why = ("is not an ObjectPose" if not isinstance(p, ObjectPose) else
                   "is not ok" if not p.ok else _pose_problem(p))
            if why is None:
                poses[j] = p
            else:
                keep(j, f"refiner {name} returned a pose that {why}")


def _observation(backend: Backend, config: EstimatorConfig) -> ObservationSpec:
    """What the estimator feeds ``backend``: its ``observation_spec`` (a learned backend's
    network fixes it), the config's ``outlier_factor`` replacing the spec's when set; the
    config's ``n_points``/``crop_size``/``outlier_factor`` for a backend without a spec."""
    spec = getattr(backend, "observation_spec", None)
    if spec is None:
        return config.observation
    if not isinstance(spec, ObservationSpec):
        raise ConfigError(f"backend {getattr(backend, 'name', backend)!r} has an "
                          f"observation_spec of type {type(spec).__name__}, not ObservationSpec")
    if config.outlier_factor is not None:
        spec = dataclasses.replace(spec, outlier_factor=config.outlier_factor)
    return spec


def _pose_problem(pose: ObjectPose) -> str | None:
    """:meth:`ObjectPose.problem`, plus the estimator's own rule: an ok pose of an object seen
    by the camera is in front of it (``t_z > 0``)."""
    problem = pose.problem()
    if problem is None and pose.ok and not pose.translation[2] > 0:
        problem = f"is behind the camera (t_z = {pose.translation[2]:.3g} m)"
    return problem


def _checked(pose: Any, category: str, score: float, source: str) -> ObjectPose:
    """``pose`` if it is a valid :class:`ObjectPose`, else a failure saying what ``source``
    returned instead."""
    if not isinstance(pose, ObjectPose):
        return ObjectPose.failure(category, PoseStatus.BACKEND_FAILED,
                                  f"{source} returned a {type(pose).__name__}, not an ObjectPose",
                                  score)
    problem = _pose_problem(pose)
    if problem is not None:
        return ObjectPose.failure(category, PoseStatus.BACKEND_FAILED,
                                  f"{source} returned an invalid pose: {problem}", score)
    return pose


def _plausible(pose: ObjectPose, prior: CategoryPrior) -> ObjectPose:
    """``pose``, or the same values with status ``implausible_size`` when its ``||s||`` is
    outside the category's plausible range (``prior.size_range_m``)."""
    rng = prior.size_range_m
    if not pose.ok or rng is None or rng[0] <= pose.scale <= rng[1]:
        return pose
    lo, hi = rng  # type: ignore[misc]
    hint = ("is the depth in metres (depth_scale: 1000 for mm, 10000 for 0.1 mm)?"
            if pose.scale > hi else "is the depth scale right (depth in metres)?")
    return pose.replace(
        status=PoseStatus.IMPLAUSIBLE_SIZE,
        message=f"estimated size ||s|| = {pose.scale:.3g} m is outside the plausible range "
                f"{lo:g}-{hi:g} m of a {pose.category}: {hint} (set `size_ranges` to change "
                "the range)")


def _checked_detections(frame: RGBDFrame, detections: Sequence[Detection]) -> list[Detection]:
    """``detections`` as a list, each a :class:`Detection` with a mask of the frame's shape
    (else :class:`InvalidInputError` naming it)."""
    dets = list(detections)
    for i, det in enumerate(dets):
        if not isinstance(det, Detection):
            raise InvalidInputError(f"detections[{i}] must be a Detection, got {type(det).__name__}")
        if det.mask.shape != frame.depth.shape:
            raise InvalidInputError(
                f"detections[{i}].mask is {det.mask.shape} but the frame is {frame.depth.shape}"
            )
    return dets
