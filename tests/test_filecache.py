"""Parsed data files are cached per version, and a fresh rewrite is never served stale."""

import os
import time

from berry_edge import filecache
from berry_edge.filecache import cached_load


def _settled(path, seconds_ago=10.0):
    t = time.time() - seconds_ago
    os.utime(path, (t, t))


def test_a_settled_file_is_parsed_once_and_a_changed_one_again(tmp_path):
    calls = []

    def parse(path):
        calls.append(path)
        return path.read_text()

    path = tmp_path / "a.txt"
    path.write_text("one")
    _settled(path)
    assert cached_load(parse, path) == cached_load(parse, path) == "one"
    assert len(calls) == 1
    path.write_text("two")  # same size, fresh: parsed every time until it settles
    assert cached_load(parse, path) == cached_load(parse, path) == "two"
    assert len(calls) == 3
    _settled(path, 5.0)
    assert cached_load(parse, path) == "two"


def test_files_younger_than_the_settle_time_are_never_cached(tmp_path, monkeypatch):
    monkeypatch.setattr(filecache, "SETTLE_S", 3600.0)
    path = tmp_path / "b.txt"
    path.write_text("x")
    _settled(path, 60.0)
    seen = []
    for _ in range(3):
        cached_load(lambda p: seen.append(p), path)
    assert len(seen) == 3
