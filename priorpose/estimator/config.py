"""The estimator configuration: which backend, priors, checkpoint and stages to use.

A configuration is a YAML/TOML file, a dict, or a preset name (``priorpose/configs/presets``).
A named model (``model: priorpose.cpu-small-v7``, :mod:`priorpose.models.registry`) gives the
backend, its weights and its observation. Every stage (backend, segmenter, classifier, refine)
is selected the same way: by a name alone, or by a mapping with ``name`` and the component's
own parameters::

    model: priorpose.cpu-small-v7
    backend: {name: geometric, icp_iterations: 30}
    segmenter: tabletop
    refine: {name: icp, with_scale: true}

``refine: {method: icp}`` (the earlier key) is still read, with a ``DeprecationWarning``;
in a mapping that has ``name``, ``method`` is the component's own parameter (the ICP refiner's
``method``).
"""

from __future__ import annotations

import dataclasses
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from priorpose.checks import check_known_keys
from priorpose.core.yaml_values import load_yaml
from priorpose.errors import ConfigError, UnknownNameError
from priorpose.observation import ObservationSpec

__all__ = ["ComponentConfig", "EstimatorConfig", "PRESET_DIR", "available_presets", "load_config"]

PRESET_DIR = Path(__file__).resolve().parent.parent / "configs" / "presets"


#: Stages whose old configs named the component under another key: ``refine: {method: ...}``.
_DEPRECATED_NAME_KEYS: dict[str, str] = {"refine": "method"}


@dataclass(frozen=True)
class ComponentConfig:
    """A registered component by name, with its keyword parameters.

    Attributes:
        name: the component's name in its stage's registry (``priorpose backends`` lists them).
        params: the keyword parameters its factory gets.
    """

    name: str
    params: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def parse(cls, value: Any, where: str) -> ComponentConfig | None:
        """A stage's entry: None/False (no stage), a name, or ``{name: ..., **params}``.

        Raises:
            ConfigError: a mapping without ``name`` or with a non-string name, or another type.

        >>> ComponentConfig.parse({"name": "icp", "with_scale": True}, "refine")
        ComponentConfig(name='icp', params={'with_scale': True})
        """
        if value is None or value is False:
            return None
        if isinstance(value, str):
            return cls(value)
        if isinstance(value, ComponentConfig):
            return value
        if isinstance(value, Mapping):
            d = dict(value)
            old = _DEPRECATED_NAME_KEYS.get(where)
            key = "name"
            if "name" not in d and old is not None and old in d:
                warnings.warn(f"{where}: {{{old}: {d[old]!r}}} is deprecated; select the "
                              f"component with {{name: {d[old]!r}}}", DeprecationWarning,
                              stacklevel=4)
                key = old
            if key not in d:
                raise ConfigError(f"{where} needs a 'name' key, got keys {sorted(d)}")
            name = d.pop(key)
            if not isinstance(name, str):
                raise ConfigError(f"{where}.{key} must be a string, got {name!r}")
            return cls(name, d)
        raise ConfigError(f"{where} must be a name or a mapping, got {type(value).__name__}")

    def to_dict(self) -> dict[str, Any]:
        """``{name: ..., **params}``, which :meth:`parse` reads back."""
        return {"name": self.name, **self.params}


@dataclass(frozen=True)
class EstimatorConfig:
    """Everything :class:`~priorpose.estimator.PoseEstimator` needs.

    Attributes:
        model: a named model (``priorpose models`` lists them): its family is the backend
            (``backend`` may then be omitted, or give that backend's parameters) and its
            released weights the checkpoint (unless ``checkpoint`` is given).
        backend: the pose backend and its parameters.
        checkpoint: weights file for learned backends (relative paths resolve against the
            config file's folder); None uses the model's weights.
        device: torch device for learned components.
        priors: ``"default"`` (the shipped priors), a folder of ``.npz`` priors, one ``.npz``,
            or an SPD-style ``(6, N, 3)`` ``.npy``.
        categories: restrict to these categories (None: every category with a prior).
        segmenter: proposes masks when ``predict`` gets no detections (None: masks required).
        classifier: labels class-agnostic detections (None: categories required).
        refine: optional refinement stage, e.g. ``{name: icp}``.
        n_points: observed points per object for a backend without an ``observation_spec``
            (a learned backend is fed what its network was trained on).
        crop_size: side of the image crop, likewise.
        min_points: objects with fewer valid depth pixels get status ``too_few_points``.
        outlier_factor: drop mask pixels whose point lies farther than this x the median
            distance from the points' median (masks that bleed onto the background; see
            :func:`~priorpose.observation.extract_observation`). None keeps every pixel, or
            applies the backend's ``observation_spec.outlier_factor`` when it has one.
        seed: seed of the point sampling (predictions are deterministic for a seed).
        size_ranges: per category, ``[lo, hi]`` plausible ``||s||`` (m) replacing the prior's
            ``size_range_m``, or null to switch the check off for that category; poses
            outside the range get status ``implausible_size`` (a wrong depth unit or scale).
    """

    model: str | None = None
    backend: ComponentConfig = field(default_factory=lambda: ComponentConfig("geometric"))
    checkpoint: str | None = None
    device: str = "cpu"
    priors: str = "default"
    categories: tuple[str, ...] | None = None
    segmenter: ComponentConfig | None = field(default_factory=lambda: ComponentConfig("tabletop"))
    classifier: ComponentConfig | None = None
    refine: ComponentConfig | None = None
    n_points: int = ObservationSpec.n_points
    crop_size: int = ObservationSpec.crop_size
    min_points: int = 32
    outlier_factor: float | None = ObservationSpec.outlier_factor
    seed: int = 0
    size_ranges: dict[str, tuple[float, float] | None] | None = None
    source: str = ""  # where the config came from (not a user key)

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls) if f.name != "source"]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "", base_dir: Path | None = None
                  ) -> EstimatorConfig:
        """Validate a mapping; unknown keys raise :class:`ConfigError` listing the valid ones."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"a config must be a mapping, got {type(d).__name__}")
        check_known_keys(d, cls.keys(), where=source or "config")
        kw: dict[str, Any] = dict(d)
        family = None
        if kw.get("model") is not None:
            from priorpose.models.registry import get_model

            if not isinstance(kw["model"], str):
                raise ConfigError(f"model must be a name like 'priorpose.cpu-small-v7', got "
                                  f"{kw['model']!r}")
            family = get_model(kw["model"]).family
        backend = ComponentConfig.parse(kw.get("backend", family or "geometric"), "backend")
        if backend is None:
            raise ConfigError("backend is required")
        if family is not None and backend.name != family:
            raise ConfigError(f"model {kw['model']!r} runs on backend {family!r}, not "
                              f"{backend.name!r}: omit `backend`, or give {family!r} with its "
                              "parameters")
        kw["backend"] = backend
        for key in ("segmenter", "classifier", "refine"):
            if key in kw:
                kw[key] = ComponentConfig.parse(kw[key], key)
        for key in ("n_points", "crop_size", "min_points", "seed"):
            if key in kw and (not isinstance(kw[key], int) or isinstance(kw[key], bool)
                              or kw[key] < (0 if key == "seed" else 1)):
                raise ConfigError(f"{key} must be a positive integer, got {kw[key]!r}")
        of = kw.get("outlier_factor")
        if of is not None and (isinstance(of, bool) or not isinstance(of, (int, float))
                               or not of > 1.0):
            raise ConfigError(f"outlier_factor must be a number > 1 or null, got {of!r}")
        if kw.get("categories") is not None:
            cats = kw["categories"]
            if isinstance(cats, str) or not all(isinstance(c, str) for c in cats):
                raise ConfigError(f"categories must be a list of names, got {cats!r}")
            kw["categories"] = tuple(cats)
        for key in ("checkpoint", "priors"):
            v = kw.get(key)
            if v is not None and not isinstance(v, (str, Path)):
                raise ConfigError(f"{key} must be a path string, got {v!r}")
            if v is not None and base_dir is not None and v != "default":
                p = Path(v).expanduser()
                kw[key] = str(p if p.is_absolute() else (base_dir / p))
            elif v is not None:
                kw[key] = str(v)
        sr = kw.get("size_ranges")
        if sr is not None:
            if not isinstance(sr, Mapping):
                raise ConfigError(f"size_ranges must map category -> [lo, hi] or null, got {sr!r}")
            ranges: dict[str, tuple[float, float] | None] = {}
            for cat, r in sr.items():
                ok = r is None or (isinstance(r, (list, tuple)) and len(r) == 2 and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)
                    and 0 <= r[0] < r[1])
                if not ok:
                    raise ConfigError(f"size_ranges[{cat!r}] must be [lo, hi] metres with "
                                      f"0 <= lo < hi, or null; got {r!r}")
                ranges[str(cat)] = None if r is None else (float(r[0]), float(r[1]))
            kw["size_ranges"] = ranges
        if not isinstance(kw.get("device", "cpu"), str):
            raise ConfigError(f"device must be a string like 'cpu' or 'cuda', got {kw['device']!r}")
        return cls(**kw, source=source)

    @property
    def observation(self) -> ObservationSpec:
        """The observation for a backend without an ``observation_spec`` of its own."""
        return ObservationSpec(self.n_points, self.crop_size, self.outlier_factor)

    def to_dict(self) -> dict[str, Any]:
        """The config as plain data (for saving or logging)."""
        out: dict[str, Any] = {}
        for k in self.keys():
            v = getattr(self, k)
            if isinstance(v, ComponentConfig):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = list(v)
            elif isinstance(v, dict):
                v = {c: None if r is None else list(r) for c, r in v.items()}
            out[k] = v
        return out


def available_presets() -> list[str]:
    """Names of the shipped presets."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def _is_model_name(name: str) -> bool:
    """``name`` is a registered model (``priorpose.cpu-small-v7``) and not a file."""
    if Path(name).suffix in (".yaml", ".yml", ".toml") or Path(name).expanduser().is_file():
        return False
    from priorpose.models.registry import list_models

    return name in list_models()


def _read_file(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"cannot read config file {path}: {e}") from e
    try:
        if path.suffix == ".toml":
            return tomllib.loads(text)
        return load_yaml(text) or {}
    except (yaml.YAMLError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"config file {path} is not valid {path.suffix[1:].upper()}: {e}") from e


def load_config(cfg: str | Path | Mapping[str, Any] | EstimatorConfig | None = None,
                **overrides: Any) -> EstimatorConfig:
    """Resolve ``cfg`` (None = the ``default`` preset; a model name such as
    ``priorpose.cpu-small-v7`` = ``{"model": name}``) and apply ``overrides``: top-level keys
    replace the config's values; a dotted key (``refine.workers``) sets one parameter of a
    section and keeps its other keys.

    Overrides whose value is None are ignored, so ``checkpoint=args.checkpoint`` keeps the
    config's checkpoint when the option was not given.
    """
    if isinstance(cfg, EstimatorConfig):
        data, source, base = cfg.to_dict(), cfg.source, None
    elif cfg is None or (isinstance(cfg, str) and not Path(cfg).suffix and "/" not in cfg):
        name = cfg or "default"
        path = PRESET_DIR / f"{name}.yaml"
        if not path.is_file():
            raise UnknownNameError("preset", name, available_presets())
        data, source, base = _read_file(path), f"preset {name!r}", PRESET_DIR
    elif isinstance(cfg, str) and "/" not in cfg and _is_model_name(cfg):
        data, source, base = {"model": cfg}, f"model {cfg!r}", None
    elif isinstance(cfg, (str, Path)):
        path = Path(cfg).expanduser()
        if not path.is_file():
            raise ConfigError(f"config file not found: {path}. Presets: {available_presets()}")
        if path.suffix not in (".yaml", ".yml", ".toml"):
            raise ConfigError(f"config file {path} must be .yaml, .yml or .toml")
        data, source, base = _read_file(path), str(path), path.parent
    elif isinstance(cfg, Mapping):
        data, source, base = dict(cfg), "dict", None
    else:
        raise ConfigError(f"cfg must be a path, a dict, a preset name or None, got {type(cfg).__name__}")
    if not isinstance(data, Mapping):
        raise ConfigError(f"config {source} must hold a mapping at top level")
    given = {k: v for k, v in overrides.items() if v is not None and "." not in k}
    for key in ("checkpoint", "priors"):  # paths given by the caller are relative to the cwd,
        v = given.get(key)                # not to the config file's folder
        if isinstance(v, (str, Path)) and v != "default" and not Path(v).expanduser().is_absolute():
            given[key] = str(Path.cwd() / Path(v).expanduser())
    merged = {**data, **given}
    for key, value in overrides.items():  # "refine.workers": one parameter of a stage
        if "." in key and value is not None:
            _set_nested(merged, key, value)
    return EstimatorConfig.from_dict(merged, source=source, base_dir=base)


def _set_nested(config: dict[str, Any], key: str, value: Any) -> None:
    """Set ``section.param`` (any depth) in ``config`` in place, keeping the section's other
    keys; a stage given by name (``refine: align``) becomes ``{name: align}`` first.

    >>> c = {"refine": "align"}
    >>> _set_nested(c, "refine.workers", 2); c
    {'refine': {'name': 'align', 'workers': 2}}
    """
    parts = key.split(".")
    if not all(parts):
        raise ConfigError(f"override {key!r} has an empty part")
    node = config
    for i, part in enumerate(parts[:-1]):
        sub = node.get(part)
        if isinstance(sub, str):
            sub = {"name": sub}
        elif sub is None:
            sub = {}
        elif not isinstance(sub, Mapping):
            raise ConfigError(f"override {key!r}: {'.'.join(parts[:i + 1])} is "
                              f"{type(sub).__name__} {sub!r}, not a section")
        node[part] = sub = dict(sub)
        node = sub
    node[parts[-1]] = value
