"""Build category shape priors: the mean shape of a set of instance meshes.

Each mesh is normalized into the NOCS canonical frame (tight box centred, diagonal 1, the
declared up axis turned to +y; :func:`priorpose.synth.load_user_mesh` does it), its surface is
sampled, and the prior is the point set ``X`` ``(n, 3)`` minimizing the mean over instances
of the Chamfer distance to their samples, optimized with Adam from the farthest-point subset
of the pooled samples of all instances.

Chamfer distance (as SPD's loss): ``CD(A, B) = mean_a min_b |a - b|^2 + mean_b min_a |a - b|^2``
(NOCS units squared).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from priorpose.checks import check_shape
from priorpose.core.prior import NOCS_CATEGORIES, CategoryPrior, default_symmetry
from priorpose.errors import InvalidInputError
from priorpose.geometry.sampling import farthest_point_sampling

__all__ = [
    "chamfer_distance",
    "mean_shape",
    "build_prior",
    "build_default_priors",
    "gaussian_prior",
]


def chamfer_distance(a: np.ndarray | torch.Tensor, b: np.ndarray | torch.Tensor) -> float:
    """Symmetric squared Chamfer distance between ``(N, 3)`` and ``(M, 3)`` point sets.

    >>> round(chamfer_distance(np.zeros((2, 3)), np.ones((1, 3))), 6)
    6.0
    """
    a_t = torch.as_tensor(np.asarray(a), dtype=torch.float64)
    b_t = torch.as_tensor(np.asarray(b), dtype=torch.float64)
    d = torch.cdist(a_t, b_t) ** 2
    return float(d.min(1).values.mean() + d.min(0).values.mean())


def _sq_dist(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``(K, n, P)`` squared distances between ``(K, n, 3)`` and ``(K, P, 3)``."""
    return (x * x).sum(-1)[..., None] + (y * y).sum(-1)[:, None] - 2 * x @ y.transpose(1, 2)


def _batched_chamfer(x: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean over the K targets ``(K, P, 3)`` of CD(x ``(n, 3)``, target), differentiable in x.

    Nearest neighbours are found without gradient; the loss on the matched pairs has the same
    gradient as the Chamfer distance and costs one gather instead of a backward through the
    distance matrix.
    """
    xk = x.expand(targets.shape[0], -1, -1)
    with torch.no_grad():
        d = _sq_dist(xk, targets)
        nn_xy, nn_yx = d.argmin(2), d.argmin(1)  # (K, n), (K, P)
    y_of_x = torch.gather(targets, 1, nn_xy[..., None].expand(-1, -1, 3))
    x_of_y = torch.gather(xk, 1, nn_yx[..., None].expand(-1, -1, 3))
    return (((xk - y_of_x) ** 2).sum(-1).mean(1) + ((targets - x_of_y) ** 2).sum(-1).mean(1)).mean()


def mean_shape(
    instances: Sequence[np.ndarray],
    n_points: int = 1024,
    iterations: int = 300,
    lr: float = 0.01,
    seed: int = 0,
    batch: int = 8,
) -> np.ndarray:
    """``(n_points, 3)`` float32 point set minimizing the mean Chamfer distance to ``instances``.

    Args:
        instances: K point sets ``(P, 3)`` (same P), NOCS units.
        n_points: size of the mean shape.
        iterations: Adam steps (learning rate decayed by cosine to 5 %).
        lr: Adam learning rate (NOCS units).
        seed: seed of the FPS start and of the instance mini-batches.
        batch: instances per Adam step (all of them when fewer).
    """
    if not instances:
        raise InvalidInputError("mean_shape needs at least one instance")
    t = torch.as_tensor(np.stack([np.asarray(p, dtype=np.float32) for p in instances]))
    check_shape(t, "K P 3", name="instances")
    pooled = t.reshape(-1, 3).numpy()
    rng = np.random.default_rng(seed)
    if len(pooled) > 16 * n_points:  # FPS cost is linear in the pool
        pooled = pooled[rng.choice(len(pooled), 16 * n_points, replace=False)]
    init = pooled[farthest_point_sampling(pooled, min(n_points, len(pooled)), seed=seed)]
    if len(init) < n_points:
        init = np.concatenate([init, init[rng.choice(len(init), n_points - len(init))]])
    x = torch.nn.Parameter(torch.as_tensor(init, dtype=torch.float32).clone())
    opt = torch.optim.Adam([x], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, iterations, eta_min=0.05 * lr)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(iterations):
        opt.zero_grad()
        pick = torch.randperm(len(t), generator=gen)[:batch]
        loss = _batched_chamfer(x, t[pick])
        loss.backward()
        opt.step()
        sched.step()
    return x.detach().numpy().astype(np.float32)


def build_prior(
    meshes: str | Path | Sequence[Any],
    category: str,
    n_points: int = 1024,
    up: str = "y",
    instance_points: int = 2048,
    iterations: int = 300,
    seed: int = 0,
) -> CategoryPrior:
    """The mean-shape prior of ``category`` from mesh files, folders or ``SynthInstance``s.

    Args:
        meshes: a folder (searched recursively), file paths, or instances that are already
            canonical (objects with a ``mesh`` attribute, e.g. from ``generate_instance``).
        category: the category; its symmetry is :func:`default_symmetry`'s.
        n_points: prior points.
        up: the mesh files' up axis (``y``/``+y``, ``-y``, ``z``, ``-z``, ``x``, ``-x``),
            turned to +y.
        instance_points: surface samples per instance.
        iterations: Adam steps of :func:`mean_shape`.
        seed: sampling and initialization seed.
    """
    from priorpose.synth import load_user_mesh, sample_surface
    from priorpose.synth.meshes.user import find_mesh_files

    if isinstance(meshes, (str, Path)) or (
        isinstance(meshes, Sequence) and meshes and isinstance(meshes[0], (str, Path))
    ):
        insts = [load_user_mesh(p, category, declared_up=up) for p in find_mesh_files(meshes)]
        source = f"{len(insts)} mesh files (up={up})"
    else:
        insts = list(meshes)
        source = f"{len(insts)} instances"
    if not insts:
        raise InvalidInputError(f"no meshes given for the prior of {category!r}")
    samples = [sample_surface(inst, instance_points, seed=seed + k) for k, inst in enumerate(insts)]
    pts = mean_shape(samples, n_points, iterations, seed=seed)
    cd = float(np.mean([chamfer_distance(pts, s) for s in samples]))
    prov = (f"mean shape of {source}, {instance_points} samples each, {n_points} points, "
            f"Adam {iterations} steps from FPS of pooled samples; mean CD to instances {cd:.5f}")
    return CategoryPrior(category, pts, default_symmetry(category), prov)


def build_default_priors(
    out_dir: str | Path | None = None,
    n_instances: int = 32,
    n_points: int = 1024,
    iterations: int = 200,
    seed: int = 0,
    categories: Sequence[str] = NOCS_CATEGORIES,
    instance_points: int = 1024,
) -> dict[str, CategoryPrior]:
    """Build (and write to ``out_dir``, default the shipped folder) the six default priors.

    Instances are ``generate_instance(category, instance_seed("train", seed, k))`` for
    ``k < n_instances``: the procedural *train* range, disjoint from the test shapes.
    """
    from priorpose.core.prior import DEFAULT_PRIOR_DIR
    from priorpose.synth import generate_instance, instance_seed

    out = Path(out_dir) if out_dir is not None else DEFAULT_PRIOR_DIR
    priors = {}
    for c in categories:
        insts = [generate_instance(c, instance_seed("train", seed, k)) for k in range(n_instances)]
        p = build_prior(insts, c, n_points=n_points, instance_points=instance_points,
                        iterations=iterations, seed=seed)
        p = CategoryPrior(c, p.points, p.symmetry,
                          f"priorpose prior build-defaults (seed {seed}): {n_instances} "
                          f"procedural train instances; {p.provenance}")
        p.save(out / f"{c}.npz")
        priors[c] = p
    return priors


def gaussian_prior(prior: CategoryPrior, n: int = 1024, seed: int = 0) -> CategoryPrior:
    """Samples of the full-covariance Gaussian fitted to ``prior``'s points (ablation prior).

    >>> p = CategoryPrior("can", np.random.default_rng(0).normal(size=(500, 3)))
    >>> g = gaussian_prior(p, 100, seed=1)
    >>> g.points.shape, bool(np.allclose(g.points, gaussian_prior(p, 100, seed=1).points))
    ((100, 3), True)
    """
    pts = np.asarray(prior.points, dtype=np.float64)
    mu, cov = pts.mean(0), np.cov(pts, rowvar=False)
    x = np.random.default_rng(seed).multivariate_normal(mu, cov, size=int(n), method="cholesky")
    return CategoryPrior(prior.category, x.astype(np.float32), prior.symmetry,
                         f"Gaussian (full covariance) fit of [{prior.provenance}], seed {seed}")
