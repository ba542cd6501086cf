"""Synthetic RGB-D data: procedural NOCS-category meshes, table-top scenes, raycast rendering.

``generate_instance`` -> ``sample_scene`` -> ``render_scene`` gives a frame with instance
mask, NOCS map and ground-truth poses; ``orbit_camera_path`` -> ``render_sequence`` the
frames of a camera moving round the table; see ``docs/synthetic.md``.
"""

from priorpose.synth.meshes import (
    CATEGORIES,
    SynthInstance,
    UserMeshSet,
    generate_instance,
    load_user_mesh,
    sample_surface,
)
from priorpose.synth.noise import DepthNoise
from priorpose.synth.render import (
    HANDLE_VISIBLE_FRACTION,
    GroundTruthObject,
    RenderedScene,
    render_scene,
)
from priorpose.synth.scene import SPLITS, Scene, SceneObject, instance_seed, sample_scene
from priorpose.synth.sequence import orbit_camera_path, render_sequence, scene_seen_from

__all__ = [
    "CATEGORIES",
    "SynthInstance",
    "generate_instance",
    "load_user_mesh",
    "UserMeshSet",
    "sample_surface",
    "DepthNoise",
    "GroundTruthObject",
    "RenderedScene",
    "render_scene",
    "HANDLE_VISIBLE_FRACTION",
    "SPLITS",
    "Scene",
    "SceneObject",
    "instance_seed",
    "sample_scene",
    "orbit_camera_path",
    "render_sequence",
    "scene_seen_from",
]
