"""Atomic writes: the old file survives a failed write, and no temporary is left behind."""

import pytest

from berry_edge.runio import atomic_path, write_csv


def test_atomic_path_replaces_on_success_and_keeps_the_old_file_on_failure(tmp_path):
    path = tmp_path / "table.csv"
    write_csv(path, [{"a": 1, "b": 2}, {"a": 3, "b": 4}])
    assert path.read_text().splitlines() == ["a,b", "1,2", "3,4"]
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("half a file")
        raise RuntimeError("killed mid-write")
    assert path.read_text().splitlines() == ["a,b", "1,2", "3,4"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.csv"]
    with atomic_path(path, ".npz") as tmp:
        assert tmp.name.endswith(".npz") and tmp.parent == tmp_path
        tmp.write_text("new")
    assert path.read_text() == "new"
