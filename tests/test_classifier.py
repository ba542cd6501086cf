"""The learned category classifier: it learns a separable toy set; the plugin stage works."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from priorpose.classify import (
    ClassifierConfig,
    LearnedClassifier,
    evaluate_classifier,
    load_classifier,
    train_classifier,
)
from priorpose.errors import CheckpointError

CATS = ("bottle", "bowl", "laptop")


class ToyShapes(Dataset):
    """Class 0: tall thin cylinders, 1: wide flat discs, 2: large boxes; colours overlap."""

    def __init__(self, n: int, seed: int):
        g = np.random.default_rng(seed)
        self.items = []
        for i in range(n):
            c = i % 3
            u = g.uniform(-1, 1, (128, 3))
            ext = [(0.03, 0.12, 0.03), (0.08, 0.03, 0.08), (0.2, 0.15, 0.25)][c]
            pts = u * np.array(ext) * g.uniform(0.8, 1.2) + np.array([0, 0, 0.7])
            crop = np.clip(g.uniform(0.3, 0.7, (3, 32, 32)), 0, 1)
            self.items.append({"points": torch.tensor(pts, dtype=torch.float32),
                               "crop": torch.tensor(crop, dtype=torch.float32),
                               "category_id": torch.tensor(c)})

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(1)
    cfg = ClassifierConfig(categories=CATS, n_points=128, crop_size=32, point_widths=(16, 32),
                           cnn_widths=(8, 8), hidden=32)
    path = tmp_path_factory.mktemp("clf") / "classifier.safetensors"
    train_classifier(ToyShapes(48, 0), path, cfg, steps=60, batch_size=16, lr=5e-3)
    return path


def test_classifier_learns_a_separable_toy_set(trained):
    model = load_classifier(trained)
    report = evaluate_classifier(model, ToyShapes(30, 1))
    assert report.n == 30
    assert report.accuracy >= 0.9, str(report)
    assert report.confusion.sum() == 30 and set(report.per_category) == set(CATS)


def test_untrained_classifier_is_near_chance():
    from priorpose.classify.model import CategoryClassifier

    torch.manual_seed(0)
    cfg = ClassifierConfig(categories=CATS, point_widths=(16, 32), cnn_widths=(8, 8), hidden=32)
    report = evaluate_classifier(CategoryClassifier(cfg), ToyShapes(30, 1))
    assert report.accuracy < 0.9


def test_learned_stage_is_registered_and_scores_uint8_crops(trained):
    from priorpose.plugin import BuildContext, build_components

    comps = build_components(load_entrypoints=False)
    assert "learned" in comps.classifiers
    with pytest.raises(CheckpointError, match="train-classifier"):
        comps.classifiers.build("learned", {"checkpoint": str(trained) + ".missing"},
                                BuildContext())
    clf = comps.classifiers.build("learned", {"checkpoint": str(trained)}, BuildContext())
    assert isinstance(clf, LearnedClassifier)
    data = ToyShapes(6, 2)
    pts = torch.stack([d["points"] for d in data.items])
    crops = torch.stack([(d["crop"].permute(1, 2, 0) * 255).to(torch.uint8) for d in data.items])
    p = clf.scores(pts, crops)
    assert p.shape == (6, 3) and torch.allclose(p.sum(1), torch.ones(6))
    assert [CATS[i] for i in p.argmax(1).tolist()] == [CATS[i % 3] for i in range(6)]
    # restricted to categories with a prior, it never answers the others
    only = LearnedClassifier.from_checkpoint(trained, allowed=["bowl", "laptop"])
    assert only.scores(pts, crops)[:, 0].max() == 0
