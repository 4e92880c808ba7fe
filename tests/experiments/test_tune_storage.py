"""``uavnav tune``'s storage and input: passwords masked everywhere, the missing database driver
named, bad URLs, agents, spaces and budgets refused in one line with exit 2 and nothing written,
and a study shorter than the default evaluation interval."""

from __future__ import annotations

import importlib.machinery
import sys
import types

import optuna
import pytest
import sqlalchemy
from optuna.trial import TrialState

from uavnav.cli import main
from uavnav.experiments import storage as S

PASSWORD = "s3cretpw"
URL = f"postgresql://alice:{PASSWORD}@127.0.0.1:5432/db"
# a smoke budget: 8 episodes x 2 seeds per trial, evaluated every 4 episodes on 3 maps
TINY = [
    "--agent", "dqn", "--episodes", "8", "--eval-every", "4", "--eval-maps", "3",
    "--set", "agent.learning_starts=16", "--no-progress",
]  # fmt: skip


def _refused(capsys, argv, out) -> str:
    """Run ``uavnav tune ARGV --out OUT``: exit 2, one error line (a short run's warm-up note
    may come before it), no traceback, nothing written; returns the line."""
    assert main(["tune", *argv, "--out", str(out)]) == 2, "a bad input did not exit with 2"
    printed = capsys.readouterr()
    lines = [x for x in printed.err.splitlines() if not x.startswith("note:")]
    assert len(lines) == 1, f"not one error line: {lines}"
    assert lines[0].startswith("uavnav tune: error: ")
    assert "Traceback" not in printed.err and printed.out == ""
    assert not out.exists(), "a refused study wrote its folder"
    return lines[0]


# ---------------------------------------------------------------------------------- masking
@pytest.mark.parametrize(
    ("url", "shown"),
    [
        (URL, "postgresql://alice:***@127.0.0.1:5432/db"),
        ("mysql+pymysql://bob:pw@db.example:3306/s", "mysql+pymysql://bob:***@db.example:3306/s"),
        ("postgresql://alice:p%40ss@h/db", "postgresql://alice:***@h/db"),
        ("postgresql://alice:a@b/c@h/db", "postgresql://alice:***@h/db"),  # an unescaped '@'
        ("postgresql://alice:pa:ss@h/db", "postgresql://alice:***@h/db"),  # a ':' in it
        ("postgresql:/alice:pw@h", "postgresql:/alice:***@h"),  # malformed, masked all the same
        ("postgresql://alice@h/db", "postgresql://alice@h/db"),  # no password
        ("sqlite:////tmp/study.db", "sqlite:////tmp/study.db"),
        ("journal:/tmp/a:b@c.log", "journal:/tmp/a:b@c.log"),  # a file name, not a password
    ],
)
def test_mask_url_shows_the_password_as_stars(url, shown):
    assert S.mask_url(url) == shown


def test_scrub_removes_the_password_as_written_and_as_decoded():
    url = "postgresql://alice:p%40ss@h/db"
    text = f"connect {url} failed: password 'p@ss' (p%40ss) refused"
    assert S.scrub(text, url) == (
        "connect postgresql://alice:***@h/db failed: password '***' (***) refused"
    )


def test_scrub_masks_every_occurrence_the_longest_form_first():
    url = f"postgresql://alice:{PASSWORD}@h/db"
    assert S.scrub(f"{PASSWORD}, then {PASSWORD} again", url) == "***, then *** again"
    # the decoded password 'ab%' lies inside the written one 'ab%25': masking it first would
    # leave '***25'
    assert S.scrub("password ab%25 refused", "postgresql://alice:ab%25@h/db") == (
        "password *** refused"
    )


def test_database_errors_raised_inside_come_out_masked():
    inner = Exception(f"server at {URL} closed the connection; password {PASSWORD}")
    with pytest.raises(RuntimeError) as err, S.storage_errors(URL):
        raise sqlalchemy.exc.OperationalError("SELECT 1", {}, inner)
    assert PASSWORD not in str(err.value), "a database error printed the password"
    assert str(err.value).startswith("--storage 'postgresql://alice:***@127.0.0.1:5432/db': ")
    with pytest.raises(RuntimeError) as err, S.storage_errors(URL):  # wrapped by Optuna
        try:
            raise sqlalchemy.exc.OperationalError("SELECT 1", {}, inner)
        except sqlalchemy.exc.OperationalError as db:
            raise optuna.exceptions.StorageInternalError("during the commit") from db
    assert PASSWORD not in str(err.value) and "the database failed" in str(err.value)
    with pytest.raises(ValueError) as err, S.storage_errors(URL):
        raise ValueError(f"bad {PASSWORD}")  # any other error holding the password, scrubbed
    assert PASSWORD not in str(err.value)
    with pytest.raises(KeyError), S.storage_errors(URL):
        raise KeyError("x")  # nothing to scrub: the error as it was


def test_a_database_error_quoting_another_url_masks_its_password_too():
    inner = Exception("redirected to postgresql://bob:hunter2@replica:5432/db")
    with pytest.raises(RuntimeError) as err, S.storage_errors(URL):
        raise sqlalchemy.exc.OperationalError("SELECT 1", {}, inner)
    assert "hunter2" not in str(err.value)
    assert "postgresql://bob:***@replica:5432/db" in str(err.value)


def test_an_error_without_the_password_comes_out_as_it_was():
    original = KeyError("x")
    with pytest.raises(KeyError) as err, S.storage_errors(URL):
        raise original
    assert err.value is original


# ---------------------------------------------------------------------------------- drivers
def _hide(monkeypatch, *modules):
    """Make ``modules`` fail to import, as when they are not installed."""
    for name in modules:
        monkeypatch.setitem(sys.modules, name, None)


def _fake_installed(monkeypatch, name):
    module = types.ModuleType(name)
    module.__spec__ = importlib.machinery.ModuleSpec(name, None)
    monkeypatch.setitem(sys.modules, name, module)


def test_postgresql_without_psycopg_names_the_package(tmp_path, capsys, monkeypatch):
    # SQLAlchemy 2.1 (what the project asks for) opens postgresql:// with psycopg 3
    assert sqlalchemy.__version__ >= "2.1"
    _hide(monkeypatch, "psycopg")
    err = _refused(capsys, [*TINY, "--trials", "1", "--storage", URL], tmp_path / "t")
    assert "'postgresql://alice:***@127.0.0.1:5432/db'" in err
    assert "opens postgresql:// with the psycopg driver" in err
    assert "pip install 'psycopg[binary]'" in err and "postgresql+psycopg2://" in err
    assert "None" not in err and PASSWORD not in err
    # psycopg2 installed instead: the message says how to use it
    _fake_installed(monkeypatch, "psycopg2")
    err = _refused(capsys, [*TINY, "--trials", "1", "--storage", URL], tmp_path / "t")
    assert "psycopg2 is installed: write postgresql+psycopg2://" in err


@pytest.mark.parametrize(
    ("url", "hidden", "says"),
    [
        (
            f"postgresql+psycopg2://alice:{PASSWORD}@h/db",
            "psycopg2",
            "needs the psycopg2 driver, which is not installed: pip install 'psycopg2-binary'",
        ),
        (
            f"mysql+pymysql://alice:{PASSWORD}@h/db",
            "pymysql",
            "needs the pymysql driver, which is not installed: pip install 'pymysql'",
        ),
        (
            f"mysql://alice:{PASSWORD}@h/db",
            "MySQLdb",
            "pip install 'mysqlclient', or install pymysql and write mysql+pymysql://",
        ),
        (
            f"mysql+mysqlconnector://alice:{PASSWORD}@h/db",
            "mysql.connector",
            "pip install 'mysql-connector-python', or install pymysql and write mysql+pymysql://",
        ),
    ],
)
def test_a_missing_driver_is_named(tmp_path, capsys, monkeypatch, url, hidden, says):
    _hide(monkeypatch, hidden)
    err = _refused(capsys, [*TINY, "--trials", "1", "--storage", url], tmp_path / "t")
    assert says in err and "alice:***@h/db" in err
    assert "None" not in err and PASSWORD not in err


def test_an_unreachable_server_is_one_masked_line(tmp_path, capsys):
    pytest.importorskip(
        "psycopg", reason='psycopg 3 is not installed: pip install "uavnav[database]"'
    )
    import socket

    with socket.socket() as s:  # a loopback port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"postgresql://alice:{PASSWORD}@127.0.0.1:{port}/db"
    err = _refused(capsys, [*TINY, "--trials", "1", "--storage", url], tmp_path / "t")
    assert f"'postgresql://alice:***@127.0.0.1:{port}/db': cannot open the database" in err
    assert PASSWORD not in err


# ---------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("url", "message"),
    [
        (f"redis://alice:{PASSWORD}@localhost", "expected a database URL"),
        ("/tmp/study.db", "expected a database URL"),
        (f"postgresql:/alice:{PASSWORD}@h/db", "expected a database URL"),
        (f"postgresql://alice:{PASSWORD}@h:port/db", "malformed URL"),
        (f"postgresql://alice:{PASSWORD}@x@h/db", "an '@' in the password is written %40"),
        ("sqlite://", "an in-memory database"),
        ("sqlite:///:memory:", "an in-memory database"),
        (f"postgresql+nosuch://alice:{PASSWORD}@h/db", "no database driver 'postgresql+nosuch'"),
        (f"postgresql+asyncpg://alice:{PASSWORD}@h/db", "Optuna needs a synchronous one"),
        ("journal:", "give the journal file"),
    ],
)
def test_bad_storage_url_is_one_line_naming_storage(tmp_path, capsys, url, message):
    err = _refused(capsys, [*TINY, "--trials", "1", "--storage", url], tmp_path / "t")
    assert "--storage" in err and message in err, err
    assert PASSWORD not in err, "the password was printed"


def test_a_sqlite_file_whose_name_holds_a_colon_and_an_at_is_accepted(tmp_path):
    # no user, no password: the ':' and '@' are the file's (masked all the same in messages)
    S.check_storage_url(f"sqlite:///{tmp_path / 'study:1@host.db'}")


def test_an_at_written_as_percent_40_in_the_password_is_accepted():
    pytest.importorskip(
        "psycopg", reason='psycopg 3 is not installed: pip install "uavnav[database]"'
    )
    S.check_storage_url("postgresql://alice:p%40ss@h/db")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (["--agent", "rainbow"], "--agent: unknown agent 'rainbow'"),
        (["--agent", "dqnn"], "did you mean 'dqn'"),
        (["--episodes", "0"], "--episodes: must be at least 1, got 0"),
        (["--eval-every", "0"], "--eval-every: must be at least 1, got 0"),
        (["--eval-maps", "0"], "--eval-maps: must be at least 1, got 0"),
        (["--trials", "0"], "--trials: must be at least 1, got 0"),
        (["--seeds", "1,1"], "--seeds '1,1': expected distinct non-negative seeds"),
        (["--startup-trials", "-1"], "--startup-trials: must be at least 0, got -1"),
    ],
)
def test_bad_agent_or_budget_is_one_line_naming_the_field(tmp_path, capsys, change, message):
    argv = [*TINY, "--trials", "1", *change]  # the option given last is the one taken
    assert message in _refused(capsys, argv, tmp_path / "t")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('["agent.lr"]\nfloat = [1e-3, 1e-3]\n', "agent.lr: low must be below high"),
        ('["agent.batch_size"]\nint = [32, 32]\n', "agent.batch_size: low must be below high"),
        ('["agent.gamma"]\nchoices = []\n', "agent.gamma: choices must be a non-empty list"),
    ],
)
def test_a_space_with_an_empty_range_is_one_line_naming_the_field(tmp_path, capsys, text, message):
    space = tmp_path / "space.toml"
    space.write_text(text)
    argv = [*TINY, "--trials", "1", "--space", str(space)]
    assert message in _refused(capsys, argv, tmp_path / "t")


# ---------------------------------------------------------------------------------- opening
class _Opened:
    """What ``open_storage`` asks of Optuna's RDBStorage: an engine."""

    def __init__(self, tmp_path):
        self.engine = sqlalchemy.create_engine(f"sqlite:///{tmp_path / 'fake.db'}")


def test_open_storage_bounds_the_wait_for_a_server_and_for_another_sqlite_worker(
    tmp_path, monkeypatch
):
    pytest.importorskip(
        "psycopg", reason='psycopg 3 is not installed: pip install "uavnav[database]"'
    )
    asked = {}

    def storage(url, engine_kwargs):
        asked[url.split(":", 1)[0]] = engine_kwargs
        return _Opened(tmp_path)

    monkeypatch.setattr(optuna.storages, "RDBStorage", storage)
    S.open_storage(URL, tmp_path)
    S.open_storage(f"sqlite:///{tmp_path / 'study.db'}", tmp_path)
    assert asked["postgresql"]["connect_args"] == {"connect_timeout": S.CONNECT_TIMEOUT_S}
    assert asked["sqlite"]["connect_args"] == {"timeout": S.SQLITE_BUSY_S}


def test_open_storage_retries_while_another_worker_creates_the_tables(tmp_path, monkeypatch):
    errors = [Exception("(sqlite3.IntegrityError) UNIQUE constraint failed: studies.study_name")]
    calls = []

    def storage(url, engine_kwargs):
        calls.append(url)
        if errors:
            raise errors.pop()
        return _Opened(tmp_path)

    monkeypatch.setattr(optuna.storages, "RDBStorage", storage)
    monkeypatch.setattr(S.time, "sleep", lambda s: None)
    assert isinstance(S.open_storage(f"sqlite:///{tmp_path / 'study.db'}", tmp_path), _Opened)
    assert len(calls) == 2, "the storage was not opened again after the race"


# ---------------------------------------------------------------------------------- short studies
def test_a_study_shorter_than_the_eval_interval_evaluates_once_at_its_end(tmp_path, capsys):
    out = tmp_path / "t"
    # the command (fewer held-out maps, for time): the default interval is 250
    argv = ["tune", "--agent", "dqn", "--trials", "2", "--episodes", "30", "--out", str(out),
            "--eval-maps", "3", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr()
    notes = [x for x in printed.err.splitlines() if "--eval-every" in x]
    assert notes == [
        "note: --eval-every = 30, the episodes of a trial (250 is more than a trial trains)"
    ]
    assert "2 of 2 trials finished" in printed.out
    study = optuna.load_study(study_name="dqn", storage=S.open_storage(None, out))
    done = study.get_trials(states=(TrialState.COMPLETE,))
    assert len(done) == 2 and all(sorted(t.intermediate_values) == [30] for t in done), (
        "each trial is not scored by one evaluation at episode 30"
    )
    assert study.user_attrs["budget"]["eval_every"] == 30
    assert main(argv) == 0, "the same command does not continue its own study"


def _claim(url: str, folder, start: float, out) -> None:
    """One worker: open the study, wait for the common start, ask for a trial, report it."""
    import time

    study = optuna.load_study(study_name="race", storage=S.open_storage(url, folder))
    while time.time() < start:
        pass
    out.put(study.ask().number)


@pytest.mark.parametrize("storage", ["journal", "sqlite"])
def test_workers_asking_at_once_never_claim_the_same_queued_trial(tmp_path, storage):
    # Optuna claims a queued trial by reading it as waiting, then marking it running: unless
    # the storage serialises the two, workers asking at once train the same trial twice
    import multiprocessing
    import time

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    ctx = multiprocessing.get_context("fork")
    for round_ in range(4):
        folder = tmp_path / str(round_)
        folder.mkdir()
        url = f"sqlite:///{folder / 'study.db'}" if storage == "sqlite" else None
        study = optuna.create_study(study_name="race", storage=S.open_storage(url, folder))
        for _ in range(3):
            study.enqueue_trial({"x": 1}, skip_if_exists=False)
        got = ctx.Queue()
        start = time.time() + 0.5
        workers = [ctx.Process(target=_claim, args=(url, folder, start, got)) for _ in range(3)]
        for w in workers:
            w.start()
        for w in workers:
            w.join(timeout=60)
        numbers = sorted(got.get(timeout=10) for _ in workers)
        assert numbers == [0, 1, 2], f"round {round_}: trials claimed {numbers}"


_WRITER = """
import sys
from pathlib import Path

import optuna

from uavnav.experiments import storage as S
from uavnav.experiments.tune import _terminate_as_interrupt

study = optuna.create_study(storage=S.open_storage(None, Path(sys.argv[1])), study_name="x")
print("ready", flush=True)
with _terminate_as_interrupt():
    try:
        sys.stdin.readline()  # the test holds the journal's lock now
        study.set_user_attr("written", True)  # waits for that lock
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
"""


def test_an_interrupted_journal_write_finishes_and_leaves_the_other_writers_lock(tmp_path):
    # an interruption while a worker waits for the journal's lock waits for its write
    import os
    import signal
    import subprocess
    import time

    from optuna.storages.journal import JournalFileSymlinkLock

    pipe = subprocess.PIPE
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(tmp_path)],
        text=True,
        stdin=pipe,
        stdout=pipe,
        stderr=pipe,
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        lock = JournalFileSymlinkLock(str(tmp_path / S.JOURNAL))
        assert lock.acquire()
        proc.stdin.write("go\n")
        proc.stdin.flush()
        time.sleep(1.0)  # the writer is waiting for the lock
        proc.send_signal(signal.SIGTERM)
        time.sleep(1.0)
        assert os.path.lexists(lock._lock_file), "the interrupted writer removed this lock"
        assert proc.poll() is None, "the writer stopped before its write"
        lock.release()
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and out.strip() == "interrupted", err
    study = optuna.load_study(study_name="x", storage=S.open_storage(None, tmp_path))
    assert study.user_attrs == {"written": True}, "the write under way was finished first"


def test_an_interruption_during_a_journal_read_comes_after_the_read(tmp_path, monkeypatch):
    # Optuna counts a journal record read before it applies it: an interruption in between
    # would leave that record out of this process's view of the study for good
    import signal

    from optuna.storages.journal import JournalFileBackend

    study = optuna.create_study(storage=S.open_storage(None, tmp_path), study_name="x")
    other = S.open_storage(None, tmp_path)  # another process's view of the study
    study.set_user_attr("kept", True)  # two records it has not read yet
    study.set_user_attr("also", True)
    read = JournalFileBackend.read_logs

    class Record(dict):  # the signal arrives as Optuna opens the record it has just counted
        def __getitem__(self, key):
            S.interrupt(signal.SIGTERM, None)  # what the worker's handler does
            return super().__getitem__(key)

    def interrupted(self, log_number_from):
        for i, log in enumerate(read(self, log_number_from)):
            yield Record(log) if i == 0 else log

    monkeypatch.setattr(JournalFileBackend, "read_logs", interrupted)
    with pytest.raises(KeyboardInterrupt):
        other.get_all_studies()
    monkeypatch.undo()
    (seen,) = other.get_all_studies()
    assert seen.user_attrs == {"kept": True, "also": True}, "a record read was skipped"
