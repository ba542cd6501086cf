import os
import pickle

import numpy as np
import pytest

from priorpose.data import safe_pickle
from priorpose.errors import DatasetError, UnsafePickleError


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_numpy_and_builtins_round_trip(tmp_path, protocol):
    obj = {
        "a": np.arange(6, dtype=np.float32).reshape(2, 3),
        "b": [np.int64(3), np.float64(2.5), np.bool_(True)],
        "c": ("x", 1, 2.0, None, {1, 2}, frozenset([3]), 1j, b"raw"),
        "d": np.zeros(2, dtype=[("x", "f4"), ("y", "i2")]),
        "e": np.array(["ab", "c"]),
    }
    p = tmp_path / "ok.pkl"
    p.write_bytes(pickle.dumps(obj, protocol=protocol))
    back = safe_pickle.load(p)
    np.testing.assert_array_equal(back["a"], obj["a"])
    assert back["b"][0] == 3 and back["b"][1] == 2.5 and back["c"] == obj["c"]
    assert back["d"].dtype == obj["d"].dtype and back["e"].tolist() == ["ab", "c"]


def test_malicious_pickle_is_refused_and_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    p = tmp_path / "evil.pkl"
    p.write_bytes(pickle.dumps({"x": _Evil(marker)}))
    with pytest.raises(UnsafePickleError) as e:
        safe_pickle.load(p)
    assert not marker.exists()
    assert str(p) in str(e.value) and "system" in str(e.value)


def test_arbitrary_class_refused(tmp_path):
    p = tmp_path / "cls.pkl"
    p.write_bytes(pickle.dumps(DatasetError("x")))
    with pytest.raises(UnsafePickleError, match="priorpose.errors"):
        safe_pickle.load(p)


def test_corrupt_and_missing(tmp_path):
    p = tmp_path / "bad.pkl"
    p.write_bytes(pickle.dumps([1, 2, 3])[:-3])
    with pytest.raises(DatasetError, match="bad.pkl"):
        safe_pickle.load(p)
    with pytest.raises(DatasetError, match="nope.pkl"):
        safe_pickle.load(tmp_path / "nope.pkl")


def test_dump_is_atomic_and_readable(tmp_path):
    p = tmp_path / "sub" / "x.pkl"
    safe_pickle.dump({"k": np.ones(3)}, p)
    assert safe_pickle.load(p)["k"].sum() == 3
    assert [f.name for f in p.parent.iterdir()] == ["x.pkl"]


def test_dump_gives_the_usual_permissions(tmp_path):
    """Labels and model pickles of a shared dataset folder must be readable by its other
    users: not the 0600 of the temporary file they are renamed from."""
    old = os.umask(0o022)
    try:
        safe_pickle.dump({"k": 1}, tmp_path / "label.pkl")
    finally:
        os.umask(old)
    assert (tmp_path / "label.pkl").stat().st_mode & 0o777 == 0o644
