"""Category priors: canonical point sets in NOCS units, with symmetry metadata.

Convention: points are in the NOCS canonical frame of their category (y up, mug handle along
+x, centred on the tight box, box diagonal about 1); see ``docs/conventions.md``.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from priorpose.checks import check_shape
from priorpose.core.files import make_readable
from priorpose.errors import InvalidInputError, UnknownCategoryError

__all__ = [
    "NOCS_CATEGORIES",
    "Symmetry",
    "CategoryPrior",
    "default_symmetry",
    "default_size_range",
    "PLAUSIBLE_SIZE_M",
    "load_default_priors",
    "DEFAULT_PRIOR_DIR",
]

#: The six NOCS categories, in class-id order (id = index + 1).
NOCS_CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")

DEFAULT_PRIOR_DIR = Path(__file__).resolve().parent.parent / "assets" / "priors"

SymmetryKind = Literal["none", "continuous_y", "discrete"]


@dataclass(frozen=True, eq=False)
class Symmetry:
    """The rotational symmetry of a category's canonical frame.

    Attributes:
        kind: ``"none"``, ``"continuous_y"`` (any rotation about the canonical y axis) or
            ``"discrete"`` (the finite group in ``rotations``).
        rotations: ``(K, 3, 3)`` for ``"discrete"``: the group elements, identity included.
    """

    kind: SymmetryKind = "none"
    rotations: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("none", "continuous_y", "discrete"):
            raise InvalidInputError(
                f"symmetry kind {self.kind!r} is not valid. Valid: "
                "['none', 'continuous_y', 'discrete']"
            )
        if self.kind == "discrete":
            if self.rotations is None:
                raise InvalidInputError("a discrete symmetry needs its rotations (K, 3, 3)")
            r = np.asarray(self.rotations, dtype=np.float64)
            check_shape(r, "K 3 3", name="symmetry rotations")
            object.__setattr__(self, "rotations", r)

    def group(self, n_continuous: int = 36) -> np.ndarray:
        """``(K, 3, 3)`` rotations of the group; continuous-y symmetry sampled ``n_continuous`` times."""
        if self.kind == "none":
            return np.eye(3)[None]
        if self.kind == "discrete":
            assert self.rotations is not None
            return self.rotations
        a = np.linspace(0, 2 * np.pi, n_continuous, endpoint=False)
        c, s = np.cos(a), np.sin(a)
        R = np.zeros((n_continuous, 3, 3))
        R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1, -s, c
        return R


def default_symmetry(category: str) -> Symmetry:
    """The NOCS benchmark's symmetry of a category: bottle, bowl, can about y; others none.

    The mug is symmetric only when its handle is hidden; that is a per-view property handled
    by the evaluation, not by the category.
    """
    return Symmetry("continuous_y") if category in ("bottle", "bowl", "can") else Symmetry()


#: Plausible ``||s||`` (box diagonal, metres) of the NOCS categories: generous bounds (about
#: 4x below and 3x above the REAL275/SynthNOCS objects) that catch a wrong depth unit or scale
#: (a 1 m can) without refusing real objects. Priors of other categories have no range unless
#: one is set.
PLAUSIBLE_SIZE_M: dict[str, tuple[float, float]] = {
    "bottle": (0.05, 1.0), "bowl": (0.05, 1.0), "camera": (0.04, 0.8),
    "can": (0.04, 0.6), "laptop": (0.1, 1.5), "mug": (0.04, 0.6),
}


def default_size_range(category: str) -> tuple[float, float] | None:
    """The plausible ``||s||`` range (m) of a NOCS category (:data:`PLAUSIBLE_SIZE_M`), else None."""
    return PLAUSIBLE_SIZE_M.get(category)


@dataclass(frozen=True, eq=False)
class CategoryPrior:
    """A category's canonical shape prior.

    Attributes:
        category: category name.
        points: ``(N, 3)`` float32 canonical points, NOCS units.
        symmetry: the category's symmetry.
        provenance: how the prior was made (free text: source, method, counts).
        size_range_m: ``(lo, hi)`` plausible ``||s||`` of the category's objects (m): the
            estimator marks poses outside it ``implausible_size``. ``"default"`` takes
            :func:`default_size_range` (None for categories outside NOCS); None: no check.
    """

    category: str
    points: np.ndarray
    symmetry: Symmetry = field(default_factory=Symmetry)
    provenance: str = ""
    size_range_m: tuple[float, float] | str | None = "default"

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float32)
        check_shape(pts, "N 3", name=f"prior points of {self.category!r}")
        if pts.shape[0] < 4:
            raise InvalidInputError(f"prior of {self.category!r} needs at least 4 points")
        if not np.all(np.isfinite(pts)):
            raise InvalidInputError(f"prior of {self.category!r} has non-finite points")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "_resampled", {})
        rng = self.size_range_m
        if isinstance(rng, str):
            if rng != "default":
                raise InvalidInputError(f"size_range_m of {self.category!r} must be (lo, hi) "
                                        f"in metres, 'default' or None, got {rng!r}")
            rng = default_size_range(self.category)
        if rng is not None:
            lo, hi = (float(v) for v in rng)
            if not (0 <= lo < hi):
                raise InvalidInputError(f"size_range_m of {self.category!r} must be 0 <= lo < "
                                        f"hi (m), got {rng!r}")
            rng = (lo, hi)
        object.__setattr__(self, "size_range_m", rng)

    def resampled(self, n: int, seed: int = 0) -> np.ndarray:
        """``(n, 3)`` points: a deterministic farthest-point subset or an upsample with repeats.

        Computed once per ``(n, seed)`` and cached (the result is read-only): backends call it
        for every object of every frame.
        """
        from priorpose.geometry.sampling import farthest_point_sampling

        cache: dict[tuple[int, int], np.ndarray] = self._resampled  # type: ignore[attr-defined]
        key = (int(n), int(seed))
        if key not in cache:
            if n == len(self.points):
                out = self.points.copy()
            elif n < len(self.points):
                out = self.points[farthest_point_sampling(self.points, n, seed=seed)]
            else:
                rng = np.random.default_rng(seed)
                extra = rng.choice(len(self.points), n - len(self.points), replace=True)
                out = np.concatenate([self.points, self.points[extra]], 0)
            out.flags.writeable = False
            cache[key] = out
        return cache[key]

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` (atomically: temp file then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        rot = self.symmetry.rotations if self.symmetry.rotations is not None else np.zeros((0, 3, 3))
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        os.close(fd)
        try:
            with open(tmp, "wb") as f:
                np.savez(
                    f,
                    points=self.points,
                    category=np.array(self.category),
                    symmetry_kind=np.array(self.symmetry.kind),
                    symmetry_rotations=rot,
                    provenance=np.array(self.provenance),
                    size_range_m=np.array(self.size_range_m if self.size_range_m is not None
                                          else [np.nan, np.nan], dtype=np.float64),
                    format_version=np.array(1),
                )
            make_readable(tmp)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)

    @classmethod
    def load(cls, path: str | Path, category: str | None = None) -> CategoryPrior:
        """Read a prior.

        Formats: priorpose ``.npz`` (see :meth:`save`); an ``(N, 3)`` ``.npy`` (``category``
        required); the SPD-style ``mean_points_emb.npy`` of shape ``(6, N, 3)`` in NOCS class
        order, from which ``category`` selects one row.
        """
        path = Path(path)
        if not path.is_file():
            raise InvalidInputError(f"prior file not found: {path}")
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                if "points" not in z:
                    raise InvalidInputError(f"{path} is not a priorpose prior (no 'points')")
                cat = str(z["category"])
                if category is not None and category != cat:
                    raise InvalidInputError(f"{path} holds the prior of {cat!r}, not {category!r}")
                kind = str(z["symmetry_kind"])
                rot = z["symmetry_rotations"] if kind == "discrete" else None
                rng: tuple[float, float] | str | None = "default"
                if "size_range_m" in z:  # NaNs: saved without a range
                    r = z["size_range_m"]
                    rng = None if not np.all(np.isfinite(r)) else (float(r[0]), float(r[1]))
                return cls(cat, z["points"], Symmetry(kind, rot), str(z["provenance"]),  # type: ignore[arg-type]
                           rng)
        if path.suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
            if category is None:
                raise InvalidInputError(f"loading {path} needs the category name")
            if arr.ndim == 3:
                if arr.shape[0] != len(NOCS_CATEGORIES):
                    raise InvalidInputError(
                        f"{path}: a stacked prior file must be (6, N, 3) in NOCS order, got {arr.shape}"
                    )
                if category not in NOCS_CATEGORIES:
                    raise UnknownCategoryError("category", category, NOCS_CATEGORIES)
                arr = arr[NOCS_CATEGORIES.index(category)]
            return cls(category, arr, default_symmetry(category), f"loaded from {path.name}")
        raise InvalidInputError(f"unknown prior format {path.suffix!r} for {path}. Valid: ['.npz', '.npy']")

    @classmethod
    def load_all(cls, path: str | Path) -> dict[str, CategoryPrior]:
        """Read every prior of a folder of ``.npz`` files or of a stacked ``(6, N, 3)`` ``.npy``."""
        path = Path(path)
        if path.is_dir():
            priors = [cls.load(p) for p in sorted(path.glob("*.npz"))]
            if not priors:
                raise InvalidInputError(f"no .npz priors in folder {path}")
            return {p.category: p for p in priors}
        if path.suffix == ".npy":
            return {c: cls.load(path, c) for c in NOCS_CATEGORIES}
        p = cls.load(path)
        return {p.category: p}


def load_default_priors() -> dict[str, CategoryPrior]:
    """The priors shipped with the package (built from the procedural generator)."""
    if not DEFAULT_PRIOR_DIR.is_dir() or not any(DEFAULT_PRIOR_DIR.glob("*.npz")):
        raise InvalidInputError(
            f"no default priors found in {DEFAULT_PRIOR_DIR}; build them with "
            "`priorpose prior build-defaults` or pass priors explicitly"
        )
    return CategoryPrior.load_all(DEFAULT_PRIOR_DIR)
