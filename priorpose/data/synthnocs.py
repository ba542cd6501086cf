"""SynthNOCS: the named default synthetic benchmark (fixed recipes per split).

``synthnocs_config("test")`` is 300 frames from seed 2026 with all six categories drawn
uniformly (balanced in expectation; the manifest records the realized counts); ``"val"``
300 frames from seed 1; ``"train"`` any number of frames from seed 0. Every split uses the
CAMERA25 camera, 1-6 category objects and 0-2 distractors per scene, and the default depth
noise. Splits use disjoint procedural instance ranges, so test shapes are never trained on.

    >>> synthnocs_config("test").seed, synthnocs_config("test").frames
    (2026, 300)
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from priorpose.data.generate import GenerationConfig, generate
from priorpose.errors import UnknownNameError

__all__ = ["SYNTHNOCS", "synthnocs_config", "build_synthnocs"]

#: The fixed recipes; ``train``'s frame count is a default that users may change.
SYNTHNOCS: dict[str, GenerationConfig] = {
    "train": GenerationConfig("train", frames=20_000, seed=0),
    "val": GenerationConfig("val", frames=300, seed=1),
    "test": GenerationConfig("test", frames=300, seed=2026),
}


def synthnocs_config(split: str, frames: int | None = None) -> GenerationConfig:
    """The SynthNOCS recipe of ``split``; ``frames`` may only change the train split's size."""
    if split not in SYNTHNOCS:
        raise UnknownNameError("SynthNOCS split", split, SYNTHNOCS)
    cfg = SYNTHNOCS[split]
    if frames is not None and frames != cfg.frames:
        if split != "train":
            raise UnknownNameError(f"SynthNOCS {split} size (fixed)", frames, [str(cfg.frames)])
        cfg = replace(cfg, frames=int(frames))
    return cfg


def build_synthnocs(out_dir: str | Path, split: str, frames: int | None = None,
                    workers: int = 1, progress: bool = True) -> dict[str, Any]:
    """Generate (or finish) SynthNOCS ``split`` in ``out_dir/{split}``; returns the manifest."""
    return generate(out_dir, synthnocs_config(split, frames), workers, progress, "SynthNOCS")
