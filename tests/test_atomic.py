"""Atomic output: a result file is either the old one or the complete new one."""

from __future__ import annotations

import pytest

from palpate.atomic import atomic_output


def test_success_replaces_and_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "sub" / "result.json"
    with atomic_output(target) as tmp:
        assert tmp.parent == target.parent and tmp != target
        tmp.write_text("first")
    assert target.read_text() == "first"
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "first"
    assert sorted(p.name for p in target.parent.iterdir()) == ["result.json"]  # no leftovers


def test_the_suffix_is_kept_for_writers_that_pick_a_format_by_it(tmp_path):
    with atomic_output(tmp_path / "a.gif", suffix=".gif") as tmp:
        assert tmp.suffix == ".gif"
        tmp.write_bytes(b"GIF89a")
    assert (tmp_path / "a.gif").read_bytes() == b"GIF89a"
