"""``uavnav tune`` on a database shared by worker processes: a throwaway PostgreSQL cluster (and
SQLite) holds one study, one worker is SIGKILLed mid-trial, and afterwards no finished trial is
lost or run twice, the killed one is failed and run again, and no file or output holds the
password."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from uavnav.experiments.storage import open_storage

PASSWORD = "s3cret-Pw9"
#: a trial of 16 episodes on one seed, evaluated every 4 episodes on 3 maps
TINY = [
    "--agent", "dqn", "--episodes", "16", "--seeds", "0", "--eval-every", "4", "--eval-maps", "3",
    "--set", "agent.learning_starts=16", "--no-progress",
]  # fmt: skip
TRIALS = 3


def _server_bin() -> Path | None:
    """The folder of PostgreSQL's initdb and pg_ctl: on PATH, else Debian's newest."""
    found = shutil.which("pg_ctl")
    if found and shutil.which("initdb"):
        return Path(found).parent
    folders = glob.glob("/usr/lib/postgresql/*/bin")
    folders = [Path(f) for f in folders if os.path.isfile(os.path.join(f, "initdb"))]
    return max(folders, key=lambda f: int(f.parent.name), default=None) if folders else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def postgres():
    """A PostgreSQL cluster of its own on a free loopback port, user alice with PASSWORD
    (scram-sha-256); as root its server runs as nobody (PostgreSQL refuses root). Yields a
    function giving the URL of a new empty database; the cluster is removed afterwards."""
    bin_dir = _server_bin()
    if bin_dir is None:
        pytest.skip(
            "PostgreSQL's server (initdb, pg_ctl) is not installed: apt-get install postgresql"
        )
    try:
        import psycopg
    except ImportError:
        pytest.skip('psycopg 3 is not installed: pip install "uavnav[database]"')
    root = Path(tempfile.mkdtemp(prefix="uavnav-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:
        try:
            nobody = pwd.getpwnam("nobody")
        except KeyError:
            shutil.rmtree(root)
            pytest.skip("tests run as root and there is no user 'nobody' to run the server")
        os.chown(root, nobody.pw_uid, nobody.pw_gid)
        if shutil.which("setpriv"):
            as_user = ["setpriv", f"--reuid={nobody.pw_uid}", f"--regid={nobody.pw_gid}",
                       "--clear-groups", "--"]  # fmt: skip
        elif shutil.which("runuser"):
            as_user = ["runuser", "-u", "nobody", "--"]
        else:
            shutil.rmtree(root)
            pytest.skip("tests run as root and neither setpriv nor runuser is there to run the "
                        "server as nobody")  # fmt: skip
    pwfile = root / "pwfile"
    pwfile.write_text(PASSWORD + "\n")
    if as_user:
        os.chown(pwfile, nobody.pw_uid, nobody.pw_gid)
    data, port = root / "data", _free_port()
    run = lambda *cmd: subprocess.run(  # noqa: E731
        [*as_user, *map(str, cmd)], check=True, capture_output=True, timeout=120, cwd=root
    )
    try:
        run(bin_dir / "initdb", "-D", data, "-U", "alice", "--auth=scram-sha-256",
            f"--pwfile={pwfile}", "--locale=C", "-E", "UTF8", "--no-sync")  # fmt: skip
        options = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off"
        run(bin_dir / "pg_ctl", "-D", data, "-l", root / "server.log", "-w", "-t", "60",
            "-o", options, "start")  # fmt: skip
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(root, ignore_errors=True)
        pytest.fail(f"the PostgreSQL cluster did not start: {exc.stderr.decode()[-500:]}")
    base = f"postgresql://alice:{PASSWORD}@127.0.0.1:{port}"
    made = iter(range(1000))

    def new_database() -> str:
        name = f"study{next(made)}"
        with psycopg.connect(f"{base}/postgres", autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {name}")
        return f"{base}/{name}"

    try:
        yield new_database
    finally:
        subprocess.run([*as_user, str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "immediate",
                        "stop"], capture_output=True, timeout=60, cwd=root)  # fmt: skip
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(params=["sqlite", "postgresql"])
def storage_url(request, tmp_path):
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'study.db'}"
    return request.getfixturevalue("postgres")()


def _tune(out, url, trials=TRIALS):
    return [sys.executable, "-m", "uavnav.cli", "tune", *TINY, "--trials", str(trials),
            "--out", str(out), "--storage", url]  # fmt: skip


def _load(url, out):
    return optuna.load_study(study_name="dqn", storage=open_storage(url, out))


def _kill_a_worker_mid_trial(procs, url, out):
    """SIGKILL the worker whose trial is past its first evaluation once another trial has
    completed; returns the trials as they were at that moment and the trial killed."""
    by_pid = {p.pid: p for p in procs}
    storage = None  # one storage for the polling (a database connection of its own)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        time.sleep(0.3)
        try:
            storage = storage or open_storage(url, out)
            trials = optuna.load_study(study_name="dqn", storage=storage).get_trials()
        except (KeyError, ValueError):  # the study is not created yet
            continue
        if not any(t.state == TrialState.COMPLETE for t in trials):
            continue
        for t in trials:
            pid = int(t.user_attrs.get("worker", ":0").rpartition(":")[2])
            if t.state == TrialState.RUNNING and t.intermediate_values and pid in by_pid:
                by_pid[pid].send_signal(signal.SIGKILL)
                by_pid[pid].wait(timeout=30)  # reaped: a dead worker, not a zombie
                return optuna.load_study(study_name="dqn", storage=storage).get_trials(), t
        if all(p.poll() is not None for p in procs):
            break
    pytest.fail("no worker was mid-trial after another trial had completed")


def test_two_workers_one_killed_mid_trial_lose_nothing_and_repeat_nothing(tmp_path, storage_url):
    out, url = tmp_path / "t", storage_url
    logs = [tmp_path / f"worker{i}.log" for i in range(2)]
    procs = [
        subprocess.Popen(_tune(out, url), stdout=log.open("w"), stderr=subprocess.STDOUT)
        for log in logs
    ]
    try:
        before, killed = _kill_a_worker_mid_trial(procs, url, out)
        for p in procs:
            p.wait(timeout=300)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    survivor = next(p for p in procs if p.returncode != -signal.SIGKILL)
    assert survivor.returncode == 0, logs[procs.index(survivor)].read_text()
    # the study resumed by a later run: it trains what is missing, and nothing more
    between = _load(url, out).get_trials()
    resumed = subprocess.run(_tune(out, url), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    after = _load(url, out).get_trials()
    for t in between:  # what the workers left, kept as it was
        if t.number == killed.number:  # still running if the survivor left before the kill
            continue
        assert (after[t.number].state, after[t.number].value) == (t.state, t.value)

    k = after[killed.number]
    assert k.state == TrialState.FAIL and k.user_attrs["failed"] == "interrupted", (
        "the killed trial is not marked failed (interrupted)"
    )
    retries = [t for t in after if t.user_attrs.get("retry_of") == killed.number]
    assert len(retries) == 1, "the killed trial is not run again exactly once"
    assert retries[0].params == killed.params and retries[0].state == TrialState.COMPLETE
    done = [t for t in after if t.state == TrialState.COMPLETE]
    assert len(done) == TRIALS, f"{len(done)} trials finished; the budget is {TRIALS}"
    assert len({tuple(sorted(t.params.items())) for t in done}) == TRIALS, (
        "a finished trial was run twice"
    )
    for t in before:  # finished before the kill: kept as they were
        if t.state == TrialState.COMPLETE:
            assert after[t.number].state == TrialState.COMPLETE
            assert after[t.number].value == t.value, f"trial {t.number} changed"
    trials_dir = out / "dqn" / "trials"
    assert sorted(p.name for p in trials_dir.iterdir()) == [f"{t.number:04d}" for t in done], (
        "the trial folders are not exactly the finished trials'"
    )
    assert (out / "dqn" / "best.toml").is_file() and (out / "report.md").is_file()
    # the password is in no file of the study folder and in no output
    for path in [*out.rglob("*"), *logs]:
        if path.is_file():
            assert PASSWORD.encode() not in path.read_bytes(), f"{path} holds the password"
    for text in (resumed.stdout, resumed.stderr):
        assert PASSWORD not in text, "the password was printed"


def test_a_wrong_password_is_one_masked_line_and_writes_nothing(tmp_path, postgres):
    url = postgres().replace(PASSWORD, "wr0ngPass")
    out = tmp_path / "t"
    proc = subprocess.run(
        _tune(out, url), capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL
    )
    errors = [x for x in proc.stderr.splitlines() if not x.startswith("note:")]
    assert proc.returncode == 2 and len(errors) == 1, proc.stderr
    assert "alice:***@127.0.0.1" in errors[0] and "password authentication failed" in errors[0]
    assert "wr0ngPass" not in proc.stderr + proc.stdout, "the password was printed"
    assert not out.exists(), "a refused study wrote its folder"


def test_the_password_can_stay_out_of_the_url(tmp_path, postgres, monkeypatch):
    # libpq reads PGPASSWORD: the command line (seen by `ps`) then holds no password at all
    url = postgres().replace(f":{PASSWORD}@", "@")
    monkeypatch.setenv("PGPASSWORD", PASSWORD)
    study = optuna.create_study(study_name="dqn", storage=open_storage(url, tmp_path))
    assert optuna.load_study(study_name="dqn", storage=open_storage(url, tmp_path)).study_name == (
        study.study_name
    )
