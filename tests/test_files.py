"""uavnav.files: atomic writes (a kill leaves the old or the new file), CsvLog (every row
readable at once, fsynced at most once a second and on demand) and JSON without NaN."""

import csv
import json
import math
import os

import pytest

from uavnav import files
from uavnav.files import CsvLog


def test_rows_are_flushed_at_once_and_fsynced_sparingly(tmp_path, monkeypatch):
    synced = []
    real_fsync = files.os.fsync
    monkeypatch.setattr(files.os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    path = tmp_path / "m.csv"
    log = CsvLog(path, ("episode", "value"), sync_every=3600.0)
    assert len(synced) == 1  # the header
    for i in range(50):
        log.write({"episode": i, "value": 0.5 * i})
        with path.open(newline="") as fh:  # another reader (or a killed process) sees the row
            assert len(list(csv.DictReader(fh))) == i + 1
    assert len(synced) == 1
    log.sync()
    assert len(synced) == 2
    log.close()
    assert len(synced) == 3
    log.close()  # closing twice is harmless


def test_rows_are_fsynced_once_the_interval_has_passed(tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr(files.os, "fsync", synced.append)
    log = CsvLog(tmp_path / "m.csv", ("episode",), sync_every=0.0)
    for i in range(5):
        log.write({"episode": i})
    assert len(synced) == 6  # the header, then every row
    log.close()


def test_atomic_write_replaces_the_file_with_a_synced_temp_file_from_its_folder(
    tmp_path, monkeypatch
):
    calls = []
    real_fsync, real_replace = files.os.fsync, files.os.replace
    monkeypatch.setattr(files.os, "fsync", lambda fd: (calls.append("fsync"), real_fsync(fd)))
    monkeypatch.setattr(
        files.os, "replace", lambda src, dst: (calls.append((src, dst)), real_replace(src, dst))
    )
    path = tmp_path / "run" / "summary.json"
    files.atomic_write_text(path, "new")
    assert calls[0] == "fsync" and len(calls) == 2, calls
    src, dst = calls[1]
    assert os.path.dirname(src) == str(path.parent) and dst == path
    assert path.read_text() == "new" and os.listdir(path.parent) == ["summary.json"]


def test_a_write_that_fails_leaves_the_old_file_and_no_temp_file(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text("old")

    def killed(fh):
        fh.write(b"half of the new")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        files.atomic_write(path, killed)
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["config.toml"]


def test_atomic_files_get_the_permissions_of_the_umask(tmp_path):
    umask = os.umask(0o022)
    try:
        files.atomic_write_text(tmp_path / "summary.json", "{}")
    finally:
        os.umask(umask)
    assert (tmp_path / "summary.json").stat().st_mode & 0o777 == 0o644


def test_an_empty_log_file_gets_its_header(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("")  # created, then killed before the header
    log = CsvLog(path, ("episode", "value"))
    log.write({"episode": 1, "value": 0.5})
    log.close()
    assert path.read_text().splitlines() == ["episode,value", "1,0.5"]


def test_json_text_writes_every_non_finite_float_as_null():
    value = {"rate": math.inf, "gaps": (1.0, math.nan), "low": [-math.inf]}
    assert json.loads(files.json_text(value)) == {"rate": None, "gaps": [1.0, None], "low": [None]}
