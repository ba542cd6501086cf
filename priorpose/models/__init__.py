"""The PriorPose network and its parts (pure torch, CPU-friendly).

``PriorPoseNet(ModelConfig)`` maps :class:`~priorpose.models.io.NetInputs` to
:class:`~priorpose.models.io.NetOutputs` (training ground truth: ``Targets``); named models
(``priorpose.cpu-small-v7``) and architectures in :mod:`~priorpose.models.registry`; fusion in
:mod:`~priorpose.models.transformer`, point ops in :mod:`~priorpose.models.ops`; ONNX and
TorchScript export in :mod:`~priorpose.models.export`.
"""

from priorpose.models.heads import rotation_6d_to_matrix
from priorpose.models.image_encoders import (
    CompactCNN,
    Dinov2Encoder,
    ImageEncoder,
    build_image_encoder,
    register_builtin_image_encoders,
    sample_point_features,
)
from priorpose.models.io import NetInputs, NetOutputs, Targets, split_batch
from priorpose.models.pointnet2 import PointNet2Encoder
from priorpose.models.priorpose_net import (
    PRESETS,
    ModelConfig,
    NetRouting,
    PriorPoseNet,
    get_preset,
    network_routing,
)
from priorpose.models.registry import (
    DEFAULT_MODEL,
    PretrainedModel,
    WeightsFile,
    create_network,
    get_model,
    list_models,
    resolve_network_config,
)
from priorpose.models.transformer import DenseTransformer, SeededTransformer
from priorpose.models.umeyama import BatchedSimilarity, umeyama_batched

__all__ = [
    "DEFAULT_MODEL",
    "PretrainedModel",
    "WeightsFile",
    "create_network",
    "get_model",
    "list_models",
    "resolve_network_config",
    "PRESETS",
    "BatchedSimilarity",
    "CompactCNN",
    "DenseTransformer",
    "Dinov2Encoder",
    "ImageEncoder",
    "ModelConfig",
    "NetInputs",
    "NetOutputs",
    "NetRouting",
    "PointNet2Encoder",
    "PriorPoseNet",
    "SeededTransformer",
    "Targets",
    "build_image_encoder",
    "get_preset",
    "network_routing",
    "register_builtin_image_encoders",
    "rotation_6d_to_matrix",
    "sample_point_features",
    "split_batch",
    "umeyama_batched",
]
