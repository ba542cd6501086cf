"""Shape priors: building category mean shapes from meshes, and the Gaussian ablation prior."""

from priorpose.priors.builder import (
    build_default_priors,
    build_prior,
    chamfer_distance,
    gaussian_prior,
    mean_shape,
)

__all__ = ["build_prior", "build_default_priors", "chamfer_distance", "gaussian_prior",
           "mean_shape"]
