"""Read and write NOCS-style results pickles (one per image), safely.

Format (the peers' ``results_*.pkl``): a dict with ``gt_class_ids (K,)``, ``gt_RTs (K, 4, 4)``,
``gt_scales (K, 3)`` NOCS extents, ``gt_handle_visibility (K,)``, ``pred_class_ids (P,)``,
``pred_RTs (P, 4, 4)``, ``pred_scales (P, 3)``, ``pred_scores (P,)``; optional ``gt_bboxes``,
``pred_bboxes`` (2D, unused by the metrics). A file may also hold a list of such dicts.
Pickles are read with :func:`priorpose.data.safe_pickle.load`, which refuses any global other
than numpy arrays/dtypes/scalars and builtin containers (:class:`UnsafePickleError`).

Class ids are NOCS's (1..6) unless the results folder holds a ``categories.json``, the class
table of a dataset of other categories (:mod:`priorpose.data.nocs_format`), which
:func:`write_results` writes for such a dataset and :func:`results_categories` reads.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from priorpose.data.safe_pickle import dump as safe_dump
from priorpose.data.safe_pickle import load as safe_load
from priorpose.errors import DatasetError, InvalidInputError
from priorpose.eval.records import EvalRecord

__all__ = ["REQUIRED_KEYS", "record_from_dict", "record_to_dict", "read_results", "result_stem",
           "write_results", "results_categories"]

REQUIRED_KEYS: tuple[str, ...] = (
    "gt_class_ids", "gt_RTs", "gt_scales", "pred_class_ids", "pred_RTs", "pred_scales",
    "pred_scores",
)


def record_from_dict(d: dict[str, Any], image_id: str) -> EvalRecord:
    """An :class:`EvalRecord` from one NOCS results dict.

    A missing ``gt_handle_visibility`` means all handles visible (SPD's ``evaluate.py``).
    """
    if not isinstance(d, dict):
        raise DatasetError(f"{image_id}: a results entry must be a dict, got {type(d).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in d]
    if missing:
        raise DatasetError(
            f"{image_id}: results dict lacks keys {missing}. Required: {list(REQUIRED_KEYS)}"
        )
    gt_ids = np.asarray(d["gt_class_ids"])
    hv = d.get("gt_handle_visibility")
    hv = np.ones(len(gt_ids.reshape(-1)), dtype=np.int32) if hv is None else np.asarray(hv)
    try:
        return EvalRecord(
            image_id, gt_ids, d["gt_RTs"], d["gt_scales"], hv, d["pred_class_ids"],
            d["pred_RTs"], d["pred_scales"], d["pred_scores"],
        )
    except InvalidInputError as e:
        raise DatasetError(f"{image_id}: {e}") from e


def record_to_dict(rec: EvalRecord) -> dict[str, Any]:
    """The NOCS results dict of a record (arrays only, so the safe loader reads it back)."""
    return {
        "gt_class_ids": rec.gt_class_ids,
        "gt_RTs": rec.gt_sRT,
        "gt_scales": rec.gt_scales,
        "gt_handle_visibility": rec.gt_handle_visible,
        "pred_class_ids": rec.pred_class_ids,
        "pred_RTs": rec.pred_sRT,
        "pred_scales": rec.pred_scales,
        "pred_scores": rec.pred_scores,
    }


def _result_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if path.is_dir():
        # SPD's evaluate.py: sorted(glob('results_*.pkl')); fall back to any pickle
        files = sorted(path.glob("results_*.pkl")) or sorted(path.glob("*.pkl"))
        if not files:
            raise DatasetError(f"no results_*.pkl or *.pkl files in {path}")
        return files
    raise DatasetError(f"results path not found: {path}")


def read_results(path: str | Path) -> list[EvalRecord]:
    """All records of a results pickle or of a folder of them (sorted by file name).

    Raises:
        DatasetError: missing files, malformed content.
        UnsafePickleError: a pickle references a forbidden global (the file is named).
    """
    records: list[EvalRecord] = []
    for f in _result_files(Path(path)):
        obj = safe_load(f)
        if isinstance(obj, list):
            records += [record_from_dict(d, f"{f.stem}[{i}]") for i, d in enumerate(obj)]
        else:
            records.append(record_from_dict(obj, f.stem))
    return records


def result_stem(image_id: str) -> str:
    """The file stem of an image's results pickle, which :func:`read_results` gives back as
    the record's ``image_id``: ``"00000/0001"`` -> ``"results_00000_0001"``."""
    return f"results_{image_id.replace('/', '_')}"


def results_categories(path: str | Path) -> tuple[str, ...]:
    """The class table of a results file or folder: its folder's ``categories.json``, else
    the NOCS categories."""
    from priorpose.core.prior import NOCS_CATEGORIES
    from priorpose.data.nocs_format import CATEGORIES_FILE, read_categories

    p = Path(path)
    table = (p if p.is_dir() else p.parent) / CATEGORIES_FILE
    return read_categories(table) if table.is_file() else NOCS_CATEGORIES


def write_results(records: Iterable[EvalRecord], out_dir: str | Path,
                  categories: Iterable[str] | None = None) -> list[Path]:
    """Write one ``results_<image_id>.pkl`` per record (``/`` in ids becomes ``_``), and the
    class table ``categories`` as ``categories.json`` when it is not the NOCS one."""
    from priorpose.data.nocs_format import write_categories

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if categories is not None:
        write_categories(out, categories)
    paths = []
    for rec in records:
        p = out / f"{result_stem(rec.image_id)}.pkl"
        safe_dump(record_to_dict(rec), p)
        paths.append(p)
    return paths
