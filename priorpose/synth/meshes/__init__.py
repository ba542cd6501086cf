"""Procedural meshes of the NOCS categories, and user meshes, in the NOCS canonical frame."""

from priorpose.synth.meshes.instance import (
    BUILDERS,
    CATEGORIES,
    SynthInstance,
    generate_instance,
    sample_surface,
)
from priorpose.synth.meshes.user import UserMeshSet, load_user_mesh

__all__ = [
    "BUILDERS",
    "CATEGORIES",
    "SynthInstance",
    "generate_instance",
    "sample_surface",
    "load_user_mesh",
    "UserMeshSet",
]
