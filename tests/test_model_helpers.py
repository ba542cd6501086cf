"""Tiny configs and synthetic batches shared by the model, loss and backend tests (no tests)."""

from __future__ import annotations

import torch

from priorpose.models import ModelConfig, NetInputs, Targets

TINY = ModelConfig(
    d_model=32, n_blocks=2, n_heads=4, n_obs_seeds=16, n_prior_seeds=8, knn_k=4, n_obs=64,
    n_prior=32, crop_size=32, d_geo=16, d_pos=8, pn2_width=8, pn2_npoints=(32, 8),
    pn2_nsamples=((8, 8), (8, 8)), pose_hidden=32,
    image_encoder_params={"out_channels": 8, "width": 8},
)


def random_rotation(B: int, gen: torch.Generator) -> torch.Tensor:
    q = torch.randn(B, 4, generator=gen)
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1).view(B, 3, 3)


def make_batch(cfg: ModelConfig = TINY, B: int = 2, seed: int = 0, P: int = 128
               ) -> tuple[NetInputs, Targets]:
    """(inputs, ground truth) for B random objects: a random canonical cloud, posed."""
    g = torch.Generator().manual_seed(seed)
    N, M, S = cfg.n_obs, cfg.n_prior, cfg.crop_size
    # skewed densities along each axis: no rotational symmetry, so the pose is well defined
    u = torch.rand(B, P, 3, generator=g)
    model = torch.stack([u[..., 0] ** 2 - 0.3, u[..., 1] ** 3 * 0.7 - 0.35,
                         u[..., 2].sqrt() * 0.4 - 0.2], -1)
    pick = torch.stack([torch.randperm(P, generator=g)[:N] for _ in range(B)])
    nocs = torch.gather(model, 1, pick.unsqueeze(-1).expand(-1, -1, 3))
    R = random_rotation(B, g)
    size = 0.1 + 0.1 * torch.rand(B, 3, generator=g)
    scale = size.norm(dim=-1)
    t = torch.tensor([0.0, 0.0, 0.8]) + 0.1 * torch.randn(B, 3, generator=g)
    points = scale.view(-1, 1, 1) * nocs @ R.transpose(1, 2) + t.unsqueeze(1)
    prior = torch.gather(model, 1, torch.arange(M).expand(B, -1).unsqueeze(-1).expand(-1, -1, 3))
    prior = prior + 0.02 * torch.randn(B, M, 3, generator=g)
    crop = torch.rand(B, 3, S, S, generator=g)
    crop_index = torch.randint(0, S * S, (B, N), generator=g)
    category_id = torch.randint(0, 6, (B,), generator=g)
    inputs = NetInputs(points=points, crop=crop, crop_index=crop_index, category_id=category_id,
                       prior=prior)
    gt = Targets(rotation=R, translation=t, size=size, nocs=nocs,
                 sym=torch.zeros(B, dtype=torch.long), points=points, model=model, scale=scale)
    return inputs, gt
