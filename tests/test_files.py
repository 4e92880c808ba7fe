"""uavnav.files.CsvLog: every row readable at once, fsynced at most once a second and on demand."""

import csv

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
