"""Named models, timm-style: ``family.tag`` names one :class:`PretrainedModel` record.

A record owns everything that identifies a model: its network (a
:class:`~priorpose.models.priorpose_net.ModelConfig`, which names the image encoder), its
observation contract (:class:`~priorpose.observation.ObservationSpec`: the ``n_obs`` and
``crop_size`` of the network plus the outlier removal it was trained with), its weights file with
the SHA-256 of the release, and the category classifier shipped with it. The family is the
backend that runs it (``priorpose``, ``priorpose-serial``, ``priorpose-noprior``); the tag is
the architecture (``cpu-small``, ``paper``: no weights, train them) or a release
(``cpu-small-v9``, the shipped one; ``cpu-small-v8``, ``-v7``, ``-v6``, ``-v5`` and ``-v4``, the
ones before, kept so that a config pinned to one gives the same poses).

One factory, :func:`resolve_network_config` / :func:`create_network`, turns a model section
(``"priorpose.cpu-small-v7"``, ``{name: priorpose.cpu-small, d_model: 64}``, the older
``{preset: cpu-small, variant: serial}`` or a checkpoint's resolved config) into a network for
training, inference and export; the name goes into every checkpoint's header
(:func:`~priorpose.train.checkpoint.save_weights`). ``priorpose models`` lists the records.

>>> get_model("priorpose.cpu-small-v7").observation
ObservationSpec(n_points=512, crop_size=96, outlier_factor=None)
>>> list_models("*cpu-small*")[:3]
['priorpose-noprior.cpu-small', 'priorpose-serial.cpu-small', 'priorpose.cpu-small']
"""

from __future__ import annotations

import fnmatch
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from priorpose.errors import CheckpointError, ConfigError, UnknownNameError
from priorpose.models.priorpose_net import ModelConfig
from priorpose.observation import ObservationSpec

__all__ = [
    "ASSET_DIR",
    "ARCHITECTURES",
    "check_model_name",
    "DEFAULT_MODEL",
    "FAMILIES",
    "PretrainedModel",
    "WeightsFile",
    "create_network",
    "family_of_variant",
    "get_model",
    "list_models",
    "observation_spec_of",
    "register_model",
    "resolve_network_config",
]

#: where shipped weights live
ASSET_DIR = Path(__file__).resolve().parent.parent / "assets" / "models"

#: family (= the backend that runs it) -> the network variant
FAMILIES: Mapping[str, str] = MappingProxyType(
    {"priorpose": "joint", "priorpose-serial": "serial", "priorpose-noprior": "noprior"})

#: the named architectures (tags without weights). ``paper``: Sec. 4 of the paper.
#: ``cpu-small``: trains at 10+ samples/s on 2 CPU threads (docs/method.md).
ARCHITECTURES: Mapping[str, ModelConfig] = MappingProxyType({
    "paper": ModelConfig(),
    "cpu-small": ModelConfig(
        d_model=96, n_blocks=3, n_heads=4, n_obs_seeds=48, n_prior_seeds=32, knn_k=16,
        n_obs=512, n_prior=256, crop_size=96, d_geo=64, d_pos=32, pn2_width=16,
        pn2_npoints=(128, 32), pn2_nsamples=((8, 16), (8, 16)), pose_hidden=128,
        image_encoder_params={"out_channels": 32, "width": 16},
    ),
})

#: the model of the ``default`` and ``priorpose`` presets
DEFAULT_MODEL = "priorpose.cpu-small-v10"


@dataclass(frozen=True)
class WeightsFile:
    """A weights file and the SHA-256 of its release.

    Attributes:
        file: a file name in ``priorpose/assets/models`` (or an absolute path).
        sha256: hex digest the file must have.
    """

    file: str
    sha256: str

    @property
    def path(self) -> Path:
        p = Path(self.file)
        return p if p.is_absolute() else ASSET_DIR / p

    def status(self) -> str:
        """``"ok"``, ``"missing"`` or ``"sha mismatch"`` (hashes the file)."""
        from priorpose.train.checkpoint import sha256_file

        if not self.path.is_file():
            return "missing"
        return "ok" if sha256_file(self.path) == self.sha256 else "sha mismatch"

    def verified_path(self, model: str) -> Path:
        """The path, after checking the file is there with the release's digest.

        Raises:
            CheckpointError: the file is missing or its SHA-256 differs from the record's.
        """
        status = self.status()
        if status == "missing":
            raise CheckpointError(f"model {model!r}: weights file {self.path} does not exist "
                                  "(reinstall priorpose, or pass checkpoint=PATH)")
        if status != "ok":
            raise CheckpointError(f"model {model!r}: weights file {self.path} is not the "
                                  f"released one (SHA-256 should be {self.sha256[:12]}...); "
                                  "reinstall priorpose, or pass checkpoint=PATH")
        return self.path


@dataclass(frozen=True)
class PretrainedModel:
    """One named model: the single owner of its identity.

    Attributes:
        name: ``family.tag``; the family is the backend that runs it.
        network: its architecture (``variant`` matches the family; ``image_encoder`` and
            ``image_encoder_params`` name its image encoder; ``n_obs``/``crop_size`` the
            observation it was trained with).
        weights: the released weights, or None for an architecture to train.
        classifier: the category classifier released with it (the ``learned`` stage's default),
            or None.
        outlier_factor: the mask-pixel outlier removal its training data used (None: off).
        description: one line for listings.
    """

    name: str
    network: ModelConfig
    weights: WeightsFile | None = None
    classifier: WeightsFile | None = None
    outlier_factor: float | None = None
    description: str = ""

    def __post_init__(self) -> None:
        family, _, tag = self.name.partition(".")
        if family not in FAMILIES or not tag:
            raise ConfigError(f"model name {self.name!r} must be FAMILY.TAG with a family in "
                              f"{sorted(FAMILIES)}")
        if self.network.variant != FAMILIES[family]:
            raise ConfigError(f"model {self.name!r} of family {family!r} needs variant "
                              f"{FAMILIES[family]!r}, got {self.network.variant!r}")
        self.observation  # noqa: B018 - validates the spec

    @property
    def family(self) -> str:
        return self.name.partition(".")[0]

    @property
    def tag(self) -> str:
        return self.name.partition(".")[2]

    @property
    def observation(self) -> ObservationSpec:
        """What its backend is fed per object."""
        return ObservationSpec(self.network.n_obs, self.network.crop_size, self.outlier_factor)

    @property
    def image_encoder(self) -> tuple[str, dict[str, Any]]:
        """``(name, params)`` of the image encoder (a registered plugin component)."""
        return self.network.image_encoder, dict(self.network.image_encoder_params)

    def n_parameters(self) -> int:
        """Parameters of the network (built on the ``meta`` device: no memory, no weights)."""
        import torch

        from priorpose.models.priorpose_net import PriorPoseNet
        from priorpose.plugin import get_components

        get_components()  # plugins are imported outside the meta device
        with torch.device("meta"):
            net = PriorPoseNet(self.network)
        return sum(p.numel() for p in net.parameters())


_MODELS: dict[str, PretrainedModel] = {}


def register_model(record: PretrainedModel) -> PretrainedModel:
    """Add a record (a name may be registered once)."""
    if record.name in _MODELS:
        raise ConfigError(f"model {record.name!r} is already registered")
    _MODELS[record.name] = record
    return record


def list_models(pattern: str = "*") -> list[str]:
    """Registered names matching an ``fnmatch`` pattern, sorted."""
    return sorted(n for n in _MODELS if fnmatch.fnmatchcase(n, pattern))


def get_model(name: str) -> PretrainedModel:
    """The record of ``name`` (raises :class:`UnknownNameError` listing the models)."""
    try:
        return _MODELS[name]
    except (KeyError, TypeError):
        raise UnknownNameError("model", name, _MODELS) from None


def family_of_variant(variant: str) -> str:
    """The family (backend name) that runs networks of ``variant``."""
    return next(f for f, v in FAMILIES.items() if v == variant)


for _tag, _arch in ARCHITECTURES.items():
    for _family, _variant in FAMILIES.items():
        register_model(PretrainedModel(
            f"{_family}.{_tag}", _arch.replace(variant=_variant),
            description=f"{_tag} architecture, {_variant} variant, no weights (train it)"))

#: the category classifier released with every cpu-small release (docs/model_zoo.md)
_CLASSIFIER = WeightsFile("classifier.safetensors",
                          "c050c42e849f2bcf6cbadfe68950a087df10d2dd5302f1155ba15ad84a913933")

#: the cpu-small releases: (tag, weights file, its SHA-256, description); each is registered
#: with the cpu-small architecture and :data:`_CLASSIFIER` (a new release is one more row)
_CPU_SMALL_RELEASES = (
    ("cpu-small-v4", "priorpose-cpu-small.safetensors",
     "306bfc80861d0162e50e2f2c59d231ffe527dc36ed3f83879eee7c47b0f687f7",
     "cpu-small trained on SynthNOCS train, 280k samples; shipped until 2026-12-16 "
     "(docs/model_zoo.md)"),
    ("cpu-small-v5", "priorpose-cpu-small-v5.safetensors",
     "528e5b30b88acfe88f066acdfd64f629270053f7a7d93cd5cab69b13d3d2e320",
     "v4 trained for 48k more samples, 328k in all; shipped until 2026-12-16 "
     "(docs/model_zoo.md)"),
    ("cpu-small-v6", "priorpose-cpu-small-v6.safetensors",
     "b381c6ab7419122bfad773dc70b0372b90d0a38db07f33cadc04b451d5b52982",
     "v5 trained for 48k more samples, 376k in all; shipped on 2026-12-16 before v7 "
     "(docs/model_zoo.md)"),
    ("cpu-small-v7", "priorpose-cpu-small-v7.safetensors",
     "41587a7520ddce777461136522e3ae84cbdcbc4d7b99ec19f1e84e68d777572c",
     "v6 trained for 48k more samples, 424k in all; shipped until 2026-12-16 "
     "(docs/model_zoo.md)"),
    ("cpu-small-v8", "priorpose-cpu-small-v8.safetensors",
     "8a361285ba734f3ad94df16164b98cabf7ed464862342a1578085b64506e9a6a",
     "v7 trained for 144k more samples, 568k in all; shipped until 2026-12-17 "
     "(docs/model_zoo.md)"),
    ("cpu-small-v9", "priorpose-cpu-small-v9.safetensors",
     "7e7d4fb15d71e739f0c54cea46f9350753b677b082884e6b0be792771845a16e",
     "v8 trained for 96k more samples, 664k in all; shipped until 2026-12-25 "
     "(docs/model_zoo.md)"),
    ("cpu-small-v10", "priorpose-cpu-small-v10.safetensors",
     "b4465b3a8109038199379d1b66f55eba8617ef3aa1b456b608dea65dec432173",
     "shipped: robust to real depth sensors; v9 + two clean stretches (v11c1) + a stretch on "
     "sensor-randomised depth, weights interpolated 0.7 / 0.3 with v11c1 (docs/model_zoo.md)"),
)
for _tag, _file, _sha, _description in _CPU_SMALL_RELEASES:
    register_model(PretrainedModel(
        f"priorpose.{_tag}", ARCHITECTURES["cpu-small"], weights=WeightsFile(_file, _sha),
        classifier=_CLASSIFIER, description=_description))


def resolve_network_config(section: str | Mapping[str, Any]) -> tuple[ModelConfig, str]:
    """A model section -> ``(network config, model name)``: the one factory.

    ``section`` is a model name, or a mapping with ``name: FAMILY.TAG`` or the older
    ``preset: TAG`` (family from ``variant``, default joint), plus :class:`ModelConfig` field
    overrides; a checkpoint's resolved dict (every field, no name) is read as is, its name
    derived from its variant with the tag ``custom``. Keys starting with ``_`` are ignored.
    The name says where the network came from; the returned config is the truth.

    Raises:
        UnknownNameError: an unknown model name or preset (the message lists them).
        ConfigError: an unknown field (the valid ones are listed) or a bad value.
    """
    if isinstance(section, str):
        section = {"name": section}
    if not isinstance(section, Mapping):
        raise ConfigError(f"a model section must be a name or a mapping, got {section!r}")
    d = {k: v for k, v in section.items() if not str(k).startswith("_")}
    name, preset = d.pop("name", None), d.pop("preset", None)
    if name is not None and preset is not None:
        raise ConfigError(f"a model section takes name ({name!r}) or preset ({preset!r}), "
                          "not both")
    if name is not None:
        base = get_model(name).network.to_dict()
    elif preset is not None:
        if preset not in ARCHITECTURES:
            raise UnknownNameError("model preset", preset, ARCHITECTURES)
        base = ARCHITECTURES[preset].to_dict()
    else:
        base = {}
    cfg = ModelConfig.from_dict({**base, **d})
    family = family_of_variant(cfg.variant)
    if name is None:
        name = f"{family}.{preset if preset is not None else 'custom'}"
    elif get_model(name).family != family:
        name = f"{family}.{get_model(name).tag}"
    return cfg, name


def check_model_name(name: str, config: Mapping[str, Any]) -> str:
    """``name`` if it is ``FAMILY.TAG`` with the family of ``config``'s network variant (the
    name of a new release need not be registered yet).

    Raises:
        ConfigError: a malformed name, or a family that runs another variant.
    """
    family, _, tag = str(name).partition(".")
    cfg, _ = resolve_network_config(_model_section(config))
    want = family_of_variant(cfg.variant)
    if family != want or not tag or "." in tag or "/" in tag:
        raise ConfigError(f"model name {name!r} must be {want}.TAG (the network is a "
                          f"{cfg.variant!r} model), e.g. {want}.cpu-small-v7")
    return str(name)


def observation_spec_of(config: Mapping[str, Any]) -> ObservationSpec:
    """The observation a checkpoint's network was built for: ``n_obs``/``crop_size`` of its
    model section and the ``outlier_factor`` of its data section (None when it has none)."""
    cfg, _ = resolve_network_config(_model_section(config))
    data = config.get("data")
    of = data.get("outlier_factor") if isinstance(data, Mapping) else None
    return ObservationSpec(cfg.n_obs, cfg.crop_size, of)


def create_network(section: str | Mapping[str, Any] | ModelConfig, context: Any = None) -> Any:
    """The :class:`~priorpose.models.priorpose_net.PriorPoseNet` of a model section (or of a
    config), its image encoder built from the plugin registry with ``context``; untrained."""
    from priorpose.models.image_encoders import build_image_encoder
    from priorpose.models.priorpose_net import PriorPoseNet

    cfg = section if isinstance(section, ModelConfig) else resolve_network_config(
        _model_section(section) if isinstance(section, Mapping) else section)[0]
    encoder = build_image_encoder(cfg.image_encoder, cfg.image_encoder_params, context)
    return PriorPoseNet(cfg, image_encoder=encoder)


def _model_section(config: Mapping[str, Any]) -> str | Mapping[str, Any]:
    """A run config's ``model`` section, or ``config`` itself when it is a model section."""
    model = config.get("model")
    return model if isinstance(model, (str, Mapping)) else config
