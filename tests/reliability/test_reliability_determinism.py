"""CPU training is bitwise reproducible with several threads; runs record what they promise."""

from __future__ import annotations

import torch
from test_model_helpers import TINY, make_batch

from priorpose.losses import LossConfig, PriorPoseLoss
from priorpose.models import PriorPoseNet


def _grads(n_categories: int, threads: int) -> dict[str, torch.Tensor]:
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        # prior tables big enough for torch to split the accumulation over threads
        cfg = TINY.replace(n_categories=n_categories, n_prior=256, d_model=64)
        net = PriorPoseNet(cfg)
        inputs, gt = make_batch(cfg, B=16, seed=3, P=300)
        # every object of one category: all rows of the batch update one embedding table
        inputs = inputs._replace(category_id=torch.zeros(16, dtype=torch.long))
        out = net(inputs)
        PriorPoseLoss(LossConfig())(out, gt)["total"].backward()
        return {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}
    finally:
        torch.set_num_threads(old)


def test_two_thread_gradients_are_bitwise_repeatable():
    """The prior embedding's gradient used to be accumulated by advanced-indexing backward,
    whose order depends on the threads: two identical 2-thread runs differed after step 1."""
    runs = [_grads(1, 2) for _ in range(3)]
    for other in runs[1:]:
        for name, g in runs[0].items():
            assert torch.equal(g, other[name]), (
                f"{name}: max |diff| {(g - other[name]).abs().max().item():.3g}, threads "
                f"{torch.get_num_threads()}, {torch.__config__.parallel_info().splitlines()[:6]}")
