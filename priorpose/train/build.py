"""From a :class:`~priorpose.train.config.RunConfig` to a model, a loss and datasets.

The model, loss and data packages are imported lazily, so the config and checkpoint modules
work without them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from torch import nn
from torch.utils.data import Dataset

from priorpose.checks import dataclass_from_dict
from priorpose.errors import ConfigError
from priorpose.train.config import DataConfig, RunConfig

if TYPE_CHECKING:
    from priorpose.data.samples import ObjectSampleDataset

__all__ = ["resolve_model_config", "build_model", "build_loss", "build_datasets"]


def resolve_model_config(section: dict[str, Any]) -> Any:
    """A model section (``{"name": "priorpose.cpu-small", ...}`` or ``{"preset": name, ...}``
    plus overrides) -> a ``ModelConfig``
    (:func:`~priorpose.models.registry.resolve_network_config`)."""
    from priorpose.models.registry import resolve_network_config

    return resolve_network_config(section)[0]


def build_model(section: dict[str, Any]) -> tuple[nn.Module, dict[str, Any]]:
    """The network of a config's ``model`` section and its resolved config dict.

    The resolved dict (every ``ModelConfig`` field, no preset name) is what checkpoints store,
    so ``create_network(config["model"])`` rebuilds the network. The image encoder comes from
    the plugin registry, so a plugin's encoder trains.
    """
    from priorpose.models.registry import create_network

    cfg = resolve_model_config(section)
    return create_network(cfg), cfg.to_dict()


def build_loss(section: dict[str, Any]) -> nn.Module:
    """``PriorPoseLoss(LossConfig(**section))`` (ConfigError on unknown keys)."""
    from priorpose.losses import LossConfig, PriorPoseLoss

    return PriorPoseLoss(dataclass_from_dict(LossConfig, section, prefix="loss"))


def build_datasets(data: DataConfig, model_cfg: Any, seed: int) -> tuple[Dataset, Dataset | None]:
    """Training and validation :class:`~priorpose.data.samples.ObjectSampleDataset`.

    ``n_points``/``crop_size`` default to the model's ``n_obs``/``crop_size``; prior points and
    categories always follow the model (``n_prior`` is fixed by its embeddings).
    """
    from priorpose.data.samples import Augment, ObjectSampleDataset

    if not data.train_roots:
        raise ConfigError("data.train_roots is empty: give at least one dataset folder")
    priors = None
    if data.priors_dir:
        from priorpose.core.prior import CategoryPrior

        priors = CategoryPrior.load_all(data.priors_dir)
    common = dict(
        priors=priors,
        categories=tuple(model_cfg.categories),
        n_points=data.n_points or model_cfg.n_obs,
        crop_size=data.crop_size or model_cfg.crop_size,
        n_prior_points=model_cfg.n_prior,
        seed=seed,
        outlier_factor=data.outlier_factor,
        cache_dir=data.cache_folder(),
        hidden_handle_symmetric=data.hidden_handle_symmetric,
    )
    augment = Augment(mask_prob=data.mask_prob, mask_dilate_px=data.mask_dilate_px,
                      mask_erode_px=data.mask_erode_px) if data.augment else None
    train = ObjectSampleDataset(data.train_roots, subset=data.train_subset or None,
                                augment=augment, **common)
    if len(train) == 0:
        from priorpose.data.nocs_format import dataset_categories, list_frames

        hint = ""
        table = dataset_categories([r for root in data.train_roots for r in list_frames(root)])
        if not set(table) & set(model_cfg.categories):
            hint = (f"; the data's categories are {list(table)} and the model's "
                    f"{list(model_cfg.categories)}: train on them with --set "
                    f"model.categories=[{','.join(table)}] --set data.priors_dir=PRIORS")
        raise ConfigError(
            f"no training samples in {data.train_roots} (subset {data.train_subset!r}); "
            f"skipped: {dict(train.skipped)}{hint}"
        )
    if data.cache_folder() is not None:
        _use_sample_cache(train, data)
    val = None
    if data.val_roots:
        val = ObjectSampleDataset(data.val_roots, subset=data.val_subset or None, augment=None,
                                  **common)
    return train, val


def _use_sample_cache(train: ObjectSampleDataset, data: DataConfig) -> None:
    """Serve ``train`` from its sample cache, unless that would not fit on the disk."""
    import os
    import shutil
    import warnings

    folder = data.cache_folder()
    assert folder is not None
    folder.mkdir(parents=True, exist_ok=True)
    v = data.sample_cache_variants
    need = len(train) * train.sample_cache_spec(v).bytes_per_item()
    free = shutil.disk_usage(folder).free
    if need > 0.8 * free:
        warnings.warn(
            f"the sample cache of {len(train)} objects needs ~{need / 2**30:.1f} GiB and "
            f"{folder} has {free / 2**30:.1f} GiB free: training reads the frames instead "
            "(slower). Set data.sample_cache to a folder with more room, or 'off'.",
            stacklevel=3,
        )
        return
    cache = train.use_sample_cache(folder, variants=v,
                                   workers=max(1, min(os.cpu_count() or 1, 8)))
    if data.sample_cache_max_gib is not None:
        from priorpose.data.sample_cache import prune_sample_caches

        for old in prune_sample_caches(folder, int(data.sample_cache_max_gib * 2**30),
                                       keep=[cache.path]):
            warnings.warn(f"removed the sample cache {old} (least recently used; the folder "
                          f"holds over data.sample_cache_max_gib="
                          f"{data.sample_cache_max_gib:g} GiB)", stacklevel=3)


def describe(config: RunConfig) -> str:
    """One line naming the config, model, variant and fusion (for logs)."""
    from priorpose.models.registry import resolve_network_config

    cfg, name = resolve_network_config(config.model)
    return (f"{config.name}: model={name} variant={cfg.variant} fusion={cfg.fusion} "
            f"steps={config.train.steps} batch={config.train.batch_size}")
