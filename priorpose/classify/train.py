"""Training, saving, loading and evaluating the category classifier."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset

from priorpose.classify.model import KIND, CategoryClassifier, ClassifierConfig
from priorpose.train.checkpoint import save_weights
from priorpose.train.distributed import SeededShardSampler, mix_seed
from priorpose.train.trainer import lr_factor

__all__ = ["ClassifierReport", "train_classifier", "evaluate_classifier"]



@dataclass
class ClassifierReport:
    """Accuracy of a classifier on a labelled set.

    Attributes:
        accuracy: fraction of items whose top class is right.
        per_category: category -> accuracy on its items (categories without items omitted).
        confusion: ``(C, C)`` counts, row = true class, column = predicted.
        n: items evaluated.
        categories: class order of ``confusion``.
    """

    accuracy: float
    per_category: dict[str, float]
    confusion: np.ndarray
    n: int
    categories: tuple[str, ...] = field(default_factory=tuple)

    def __str__(self) -> str:
        per = ", ".join(f"{c} {a:.3f}" for c, a in self.per_category.items())
        return f"accuracy {self.accuracy:.3f} on {self.n} objects ({per})"


def train_classifier(
    dataset: Dataset,
    out: str | Path,
    cfg: ClassifierConfig | None = None,
    *,
    steps: int = 1500,
    batch_size: int = 32,
    lr: float = 2e-3,
    seed: int = 0,
    device: str = "cpu",
) -> Path:
    """Train on items with ``points``, ``crop`` and ``category_id`` and save to ``out``.

    ``category_id`` must index ``cfg.categories``. Uses AdamW with warm-up + cosine and the
    same seeded batch order as the pose trainer. Writes ``out`` (safetensors, config in the
    header) and ``out.sha256``.
    """
    cfg = cfg or ClassifierConfig()
    torch.manual_seed(mix_seed(seed, 11))
    model = CategoryClassifier(cfg).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    warm = max(1, steps // 20)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, steps, warm, 0.01))
    sampler = SeededShardSampler(len(dataset), min(batch_size, len(dataset)), seed)  # type: ignore[arg-type]
    step = 0
    model.train()
    while step < steps:
        epoch = step // sampler.batches_per_epoch
        for batch in DataLoader(dataset, batch_sampler=sampler.batches(epoch)):
            logits = model(batch["points"].to(device), batch["crop"].to(device))
            loss = F.cross_entropy(logits, batch["category_id"].to(device), label_smoothing=0.05)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            sched.step()
            step += 1
            if step >= steps:
                break
    config = {"kind": KIND, "classifier": cfg.to_dict(), "train": {
        "steps": steps, "batch_size": batch_size, "lr": lr, "seed": seed}}
    return save_weights(out, model.state_dict(), config, step=steps)


@torch.no_grad()
def evaluate_classifier(
    model: CategoryClassifier, dataset: Dataset, batch_size: int = 64, device: str = "cpu"
) -> ClassifierReport:
    """Top-1 accuracy, per-category accuracy and confusion matrix on a labelled dataset."""
    model.eval().to(device)
    cats = tuple(model.cfg.categories)
    conf = np.zeros((len(cats), len(cats)), dtype=np.int64)
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        pred = model(batch["points"].to(device), batch["crop"].to(device)).argmax(1).cpu()
        for t, p in zip(batch["category_id"].tolist(), pred.tolist()):
            conf[t, p] += 1
    n = int(conf.sum())
    per = {c: float(conf[i, i] / conf[i].sum()) for i, c in enumerate(cats) if conf[i].sum()}
    return ClassifierReport(float(np.trace(conf) / max(n, 1)), per, conf, n, cats)
