"""Built-in plugin: the ``learned`` category classifier."""

from __future__ import annotations

from pathlib import Path

from priorpose.plugin.registry import BuildContext, Registry
from priorpose.plugin.spec import hookimpl


def default_checkpoint(context: BuildContext) -> Path:
    """The classifier released with the configured model (``context.model``), else with the
    default model (:data:`~priorpose.models.registry.DEFAULT_MODEL`): the model record owns it.
    """
    from priorpose.models.registry import DEFAULT_MODEL, get_model

    for name in (context.model, DEFAULT_MODEL):
        weights = get_model(name).classifier if name is not None else None
        if weights is not None:
            return weights.path
    from priorpose.errors import CheckpointError

    raise CheckpointError(f"models {context.model!r} and {DEFAULT_MODEL!r} have no released "
                          "classifier: pass checkpoint=PATH")


def build_learned_classifier(context: BuildContext, checkpoint: str | None = None,
                             device: str | None = None):
    """``learned``: PointNet + tiny CNN classifier (``priorpose train-classifier``).

    Args:
        context: build context; its ``priors`` restrict the answers to known categories and
            its ``device`` is the default device.
        checkpoint: weights file; default the one released with the configured model
            (:func:`default_checkpoint`: ``priorpose/assets/models/classifier.safetensors``).
        device: torch device (default the context's).
    """
    from priorpose.classify.learned import LearnedClassifier
    from priorpose.errors import CheckpointError

    path = Path(checkpoint) if checkpoint else default_checkpoint(context)
    if not path.is_file():
        raise CheckpointError(
            f"classifier checkpoint {path} does not exist. Train one with "
            f"`priorpose train-classifier --data DATA_DIR --out {path}` or pass "
            "checkpoint=PATH"
        )
    return LearnedClassifier.from_checkpoint(path, device=device or context.device,
                                             allowed=list(context.priors) or None)


@hookimpl
def priorpose_register_classifiers(registry: Registry) -> None:
    registry.register("learned", build_learned_classifier,
                      description="PointNet + tiny CNN on points and crop (trained weights)")
