"""The one atomic-write helper (uavnav.fileio): content, file mode, and an interrupted write."""

import json
import os
import stat

import pytest

from uavnav.fileio import write_json_atomic, write_text_atomic


def test_writes_the_text_with_a_plain_files_mode_and_no_leftovers(tmp_path):
    p = tmp_path / "sub" / "a.md"
    write_text_atomic(p, "one\n")
    write_text_atomic(p, "two\n")
    assert p.read_text() == "two\n" and sorted(x.name for x in p.parent.iterdir()) == ["a.md"]
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask


def test_a_failed_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "r.json"
    write_json_atomic(p, {"b": 1, "a": [1, 2]})
    assert p.read_text() == json.dumps({"a": [1, 2], "b": 1}, indent=1, sort_keys=True)
    with pytest.raises(TypeError):
        write_text_atomic(p, 3)                         # fails inside the write
    assert json.loads(p.read_text()) == {"a": [1, 2], "b": 1}
    assert sorted(x.name for x in tmp_path.iterdir()) == ["r.json"]
