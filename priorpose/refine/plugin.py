"""Built-in plugin: registers the ``icp`` refiner."""

from __future__ import annotations

from priorpose.plugin.registry import BuildContext, Registry
from priorpose.plugin.spec import hookimpl


def build_icp_refiner(
    context: BuildContext,
    method: str = "both",
    with_scale: bool | str = "auto",
    robust_kernel: str = "tukey",
    kernel_k: float = 0.5,
    distances: tuple[float, ...] = (0.1, 0.05, 0.025),
    iterations: int = 30,
    eval_distance: float = 0.03,
    min_fitness: float = 0.6,
    fitness_tolerance: float = 0.02,
    min_rmse_gain: float = 0.02,
    min_fitness_gain: float = 0.05,
    rotation: str = "auto",
    max_rotation_deg: float = 20.0,
    max_translation: float = 0.3,
    max_scale_change: float = 0.25,
    min_points: int = 30,
    min_planarity: float = 0.03,
    normal_radius: float = 0.08,
    outlier_neighbors: int = 20,
    outlier_std_ratio: float = 2.5,
):
    """Build an :class:`~priorpose.refine.IcpRefiner`; parameters as in ``IcpRefinerConfig``."""
    from priorpose.refine.icp import IcpRefiner, IcpRefinerConfig

    config = IcpRefinerConfig(
        method=method, with_scale=with_scale, robust_kernel=robust_kernel, kernel_k=kernel_k,
        distances=tuple(distances), iterations=iterations, eval_distance=eval_distance,
        min_fitness=min_fitness, fitness_tolerance=fitness_tolerance,
        min_rmse_gain=min_rmse_gain, min_fitness_gain=min_fitness_gain,
        rotation=rotation, max_rotation_deg=max_rotation_deg, max_translation=max_translation,
        max_scale_change=max_scale_change, min_points=min_points, min_planarity=min_planarity,
        normal_radius=normal_radius, outlier_neighbors=outlier_neighbors,
        outlier_std_ratio=outlier_std_ratio,
    )
    return IcpRefiner(config)


@hookimpl
def priorpose_register_refiners(registry: Registry) -> None:
    registry.register(
        "icp", build_icp_refiner,
        description="Open3D ICP (point-to-plane + scaled point-to-point), kept only if it helps",
    )
