"""Writing files (_io.py): the atomic write (umask mode, the old file kept on failure) and the
one JSON writer (NaN/inf as null, numpy scalars and arrays, keys as strings)."""
import json
import os

import numpy as np
import pytest


def test_atomic_write_keeps_the_umask_mode_and_the_old_file_on_failure(tmp_path):
    from casadi_hbm._io import atomic_path, atomic_write, to_json, write_json
    old = os.umask(0o027)
    try:
        atomic_write(tmp_path / "a.txt", "new")
        assert os.umask(0o027) == 0o027                     # the umask was left alone
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").read_text() == "new"
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "a.txt") as tmp:
        tmp.write_text("half")
        raise RuntimeError("the writer failed")
    assert (tmp_path / "a.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]      # no temporary left
    data = write_json(tmp_path / "b.json", {"x": np.float64("nan"), 1: (np.int64(2), np.True_)})
    assert data == {"x": None, "1": [2, True]}
    assert json.loads((tmp_path / "b.json").read_text()) == data
    assert to_json([float("inf"), np.arange(2)]) == "[null, [0, 1]]"


def test_json_never_writes_nan():
    """What every --json output goes through (cli prints _io.to_json)."""
    import json

    import numpy as np

    from casadi_hbm._io import to_json
    out = json.loads(to_json({"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64(2.5)}))
    assert out == {"a": None, "b": [1.0, None], "c": 2.5}
