"""The geometric backend: found through its entry point, accurate on rendered tabletop views."""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pytest
from _render import render_view
from priorpose.backends.base import Backend
from priorpose.core import PoseStatus
from priorpose.errors import ConfigError
from priorpose.geometry import geodesic_angle_deg, y_axis_angle_deg
from priorpose.plugin import BuildContext, build_components
from priorpose.synth.meshes import generate_instance

from priorpose_geometric import GeometricBackend
from priorpose_geometric import plugin as geometric_plugin


def prior_points(category: str) -> np.ndarray:
    """A stand-in category prior: another instance of the category (not the observed one)."""
    return np.asarray(generate_instance(category, 100).mesh.sample(1024, seed=0))


def test_registered_through_the_installed_entry_point():
    eps = importlib.metadata.entry_points(group="priorpose")
    assert "geometric" in [ep.name for ep in eps], "run: pip install -e plugins/priorpose-geometric"
    comps = build_components(disabled=set())
    assert "geometric" in comps.backends
    assert comps.backends.get("geometric").plugin == "geometric"
    backend = comps.backends.build("geometric", {"n_yaw": 8}, BuildContext(seed=3))
    assert isinstance(backend, Backend) and backend.config.n_yaw == 8 and backend.seed == 3


def test_blocked_by_name():
    comps = build_components(disabled={"geometric"})
    assert "geometric" not in comps.backends and "geometric" in comps.blocked


def test_unknown_parameter_names_the_valid_ones():
    comps = build_components(disabled=set(), load_entrypoints=False,
                             extra_plugins={"geometric": geometric_plugin})
    with pytest.raises(ConfigError, match="n_yaw"):
        comps.backends.build("geometric", {"n_yaws": 8}, BuildContext())
    with pytest.raises(ConfigError, match="n_yaw"):
        comps.backends.build("geometric", {"n_yaw": 0}, BuildContext())


@pytest.mark.parametrize(
    ("category", "seed", "yaw"),
    [("mug", 1, -0.6), ("mug", 3, 2.8), ("can", 2, 1.5), ("bottle", 3, 2.8), ("camera", 2, 1.5)],
)
def test_pose_of_a_rendered_tabletop_view(category, seed, yaw):
    view = render_view(generate_instance(category, seed).mesh, category, prior_points(category),
                       yaw=yaw, seed=seed)
    [pose] = GeometricBackend().estimate(view.batch)
    gt = view.gt
    assert pose.ok, pose.message
    if category in ("can", "bottle"):
        assert y_axis_angle_deg(pose.rotation, gt.rotation) < 10.0
    else:
        assert geodesic_angle_deg(pose.rotation, gt.rotation) < 10.0
    assert np.linalg.norm(pose.translation - gt.translation) < 0.02
    assert np.all(np.abs(pose.size / gt.size - 1) < 0.2)
    assert pose.extras["support_plane"] is True
    assert 0 < pose.score <= 1 and pose.extras["timings_ms"]["total"] > 0


def test_symmetric_rotation_is_canonical():
    """For a can the rotation about y is fixed by the rule (canonical z faces the camera)."""
    view = render_view(generate_instance("can", 2).mesh, "can", prior_points("can"), yaw=1.5)
    [pose] = GeometricBackend().estimate(view.batch)
    to_camera = -pose.translation / np.linalg.norm(pose.translation)
    z, y = pose.rotation[:, 2], pose.rotation[:, 1]
    horizontal = to_camera - (to_camera @ y) * y
    assert z @ horizontal / np.linalg.norm(horizontal) > 0.999


def test_without_a_table_the_principal_axes_are_tried():
    view = render_view(generate_instance("bottle", 2).mesh, "bottle", prior_points("bottle"),
                       yaw=1.5, table=False)
    [pose] = GeometricBackend(config=None).estimate(view.batch)
    assert pose.ok and pose.extras["support_plane"] is False
    assert pose.extras["n_hypotheses"] == 6
    assert y_axis_angle_deg(pose.rotation, view.gt.rotation) < 15.0
    assert np.linalg.norm(pose.translation - view.gt.translation) < 0.03


def test_too_few_points_is_a_status_not_an_error():
    view = render_view(generate_instance("mug", 1).mesh, "mug", prior_points("mug"), yaw=0.0)
    obs = view.batch.observations[0]
    few = type(obs)(obs.points[:3].repeat(100, 0), obs.pixels, obs.crop, obs.crop_index,
                    obs.window, 3)
    batch = type(view.batch)(view.batch.frame, view.batch.detections, [few],
                             view.batch.categories, view.batch.priors)
    [pose] = GeometricBackend().estimate(batch)
    assert pose.status is PoseStatus.TOO_FEW_POINTS and "points" in pose.message
