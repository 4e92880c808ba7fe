"""Where a study lives: its storage URL checked, its password masked, Optuna's storage opened.

``uavnav tune --storage URL`` takes a database (``sqlite:///FILE``,
``postgresql://USER:PASS@HOST:PORT/DB``, ``mysql+pymysql://...``) or an Optuna journal file
(``journal:FILE``); without it a study lives in ``DIR/study.log``. The password is never printed
or written: a message shows the URL with it as ``***`` (:func:`mask_url`), and any error text
that passes through here (SQLAlchemy's and the drivers' included) is scrubbed of it
(:func:`scrub`). A missing database driver is named before anything is written: SQLAlchemy
picks the driver of a URL without one (``postgresql://`` is psycopg 3 from SQLAlchemy 2.1 on,
psycopg2 before), so the message names the package that SQLAlchemy asked for.

SQLAlchemy (the ``database`` extra) and Optuna are imported inside the functions that use them:
the command line loads this module.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import re
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import unquote

JOURNAL = "study.log"
SCHEMES = ("sqlite", "postgresql", "mysql")
MASK = "***"
#: the pip requirement of each SQLAlchemy driver name (``dialect.driver``)
DRIVER_PACKAGES = {
    "psycopg": "psycopg[binary]",
    "psycopg2": "psycopg2-binary",
    "pg8000": "pg8000",
    "pymysql": "pymysql",
    "mysqldb": "mysqlclient",
    "mysqlconnector": "mysql-connector-python",
    "mariadbconnector": "mariadb",
}
#: seconds a server has to answer before opening the storage fails
CONNECT_TIMEOUT_S = 10
#: seconds a SQLite worker waits for another's transaction before the database is "locked"
SQLITE_BUSY_S = 60.0
_TIMEOUT_DRIVERS = ("psycopg", "psycopg2", "pymysql", "mysqldb")
#: words of the errors two workers creating the same tables at once get (the later one retries)
_RACE = ("already exists", "unique", "duplicate key", "locked", "deadlock")
_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*:/*")
_USERINFO = re.compile(r"(\b[A-Za-z][A-Za-z0-9+.-]*://[^:/@\s'\"]*):[^@\s'\"]*@")


def _split(url: str) -> tuple[str, str | None, str]:
    """``(scheme://user, password or None, @rest)`` of a URL, malformed ones too: the password
    is what lies between the user's ':' and the last '@' (so one with an unescaped '@' or '/'
    stays hidden whole)."""
    start = _SCHEME.match(url)
    if start is None or url.startswith("journal:"):
        return url, None, ""
    body = url[start.end() :]
    at = body.rfind("@")
    colon = body.find(":", 0, at) if at >= 0 else -1
    if colon < 0:
        return url, None, ""
    return url[: start.end()] + body[:colon], body[colon + 1 : at], body[at:]


def mask_url(url: str | None) -> str | None:
    """``url`` with its password shown as ``***``: ``postgresql://alice:***@host/db``."""
    if url is None:
        return None
    head, password, tail = _split(url)
    return url if password is None else f"{head}:{MASK}{tail}"


def _secrets(url: str | None) -> list[str]:
    """The password of ``url`` as written and as decoded, longest first."""
    if not url:
        return []
    _, password, _ = _split(url)
    if not password:
        return []
    return sorted({password, unquote(password)} - {""}, key=len, reverse=True)


def scrub(text: str, url: str | None = None) -> str:
    """``text`` with ``url`` masked and ``url``'s password replaced by ``***`` wherever it
    appears."""
    if url:
        text = text.replace(url, mask_url(url))
    for secret in _secrets(url):
        text = text.replace(secret, MASK)
    return text


def _first_line(exc: BaseException, url: str | None) -> str:
    """The first line of a database error, scrubbed of ``url``'s password and of the password
    of any other ``scheme://user:password@`` it quotes."""
    text = scrub(str(exc), url).strip()
    if not text:
        return type(exc).__name__
    return _USERINFO.sub(rf"\1:{MASK}@", text.splitlines()[0])


def check_storage_url(url: str) -> None:
    """Refuse, in one line naming ``--storage`` (password masked), a URL that is not a journal
    file or a database SQLAlchemy can open here: an unknown scheme, a malformed URL, an
    in-memory SQLite database, an unknown or async driver, or a driver not installed."""
    if url.startswith("journal:"):
        if url[len("journal:") :]:
            return
        raise ValueError("--storage 'journal:': give the journal file, journal:FILE")
    shown = repr(mask_url(url))
    scheme = url.split("://", 1)[0].split("+", 1)[0] if "://" in url else ""
    if scheme not in SCHEMES:
        raise ValueError(
            f"--storage {shown}: expected a database URL (sqlite:///FILE, "
            "postgresql://USER:PASS@HOST:PORT/DB, mysql+pymysql://...) or journal:FILE"
        )
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError

    try:
        parsed = make_url(url)
    except ValueError as exc:  # a port that is not a number
        raise ValueError(f"--storage {shown}: malformed URL ({scrub(str(exc), url)})") from None
    except ArgumentError:
        raise ValueError(
            f"--storage {shown}: malformed URL (expected SCHEME://USER:PASS@HOST:PORT/DB)"
        ) from None
    _, password, _ = _split(url)
    # a SQLite URL without user or password: its ':' and '@' are the file name's
    file_name = scheme == "sqlite" and parsed.username is None and parsed.password is None
    if password is not None and not file_name and parsed.password != unquote(password):
        raise ValueError(
            f"--storage {shown}: malformed URL (an '@' in the password is written %40)"
        )
    if scheme == "sqlite" and parsed.database in (None, "", ":memory:"):
        raise ValueError(
            f"--storage {shown}: an in-memory database, which no other worker or later run can "
            "read; give a file, sqlite:///FILE"
        )
    try:
        dialect = parsed.get_dialect()
    except NoSuchModuleError:
        raise ValueError(
            f"--storage {shown}: SQLAlchemy has no database driver {parsed.drivername!r}"
        ) from None
    if getattr(dialect, "is_async", False):
        raise ValueError(
            f"--storage {shown}: {dialect.driver} is an asyncio driver; Optuna needs a "
            f"synchronous one (e.g. {_default_hint(scheme)})"
        )
    problem = _missing_driver(dialect, scheme, "+" in parsed.drivername)
    if problem:
        raise ValueError(f"--storage {shown}: {problem}")


def _default_hint(scheme: str) -> str:
    return {"postgresql": "postgresql+psycopg://", "mysql": "mysql+pymysql://"}.get(
        scheme, f"{scheme}://"
    )


def _missing_driver(dialect, scheme: str, explicit: bool) -> str | None:
    """What to install when ``dialect``'s driver module does not import; None when it does."""
    import sqlalchemy

    load = getattr(dialect, "import_dbapi", None) or dialect.dbapi
    try:
        load()
    except ImportError as exc:
        driver = dialect.driver
        package = DRIVER_PACKAGES.get(driver, exc.name or driver)
        if explicit:
            said = f"{scheme}+{driver}:// needs the {driver} driver"
        else:
            said = f"SQLAlchemy {sqlalchemy.__version__} opens {scheme}:// with the {driver} driver"
        if exc.name is None:  # the module is there but does not load (a library it needs)
            return f"{said}, which does not load ({exc}): pip install --force-reinstall {package!r}"
        text = f"{said}, which is not installed: pip install {package!r}"
        if scheme == "postgresql" and driver == "psycopg":
            text += ' (or "uavnav[database]")'
            if importlib.util.find_spec("psycopg2") is not None:
                text += "; psycopg2 is installed: write postgresql+psycopg2:// to use it"
            else:
                text += ", or for psycopg2 write postgresql+psycopg2://"
        elif scheme == "postgresql" and driver == "psycopg2":
            text += ", or install psycopg[binary] and write postgresql+psycopg://"
        elif scheme == "mysql" and driver != "pymysql":
            text += ", or install pymysql and write mysql+pymysql://"
        return text
    return None


def _driver(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).get_dialect().driver


class _Held:
    """Journal calls under way in this process, and an interruption held until they end."""

    depth = 0
    pending = False


def interrupt(signum, frame) -> None:
    """A SIGINT/SIGTERM handler: ``KeyboardInterrupt`` now, or once this process's journal call
    under way is done. Interrupted mid-call, Optuna's journal can skip a record in this
    process's view of the study (it counts a record read before applying it), leave its lock
    file for the other workers to wait out, or remove another process's lock."""
    if _Held.depth:
        _Held.pending = True
    else:
        raise KeyboardInterrupt


@contextlib.contextmanager
def _interrupts_held() -> Iterator[None]:
    _Held.depth += 1
    try:
        yield
    finally:
        _Held.depth -= 1
        if not _Held.depth and _Held.pending:
            _Held.pending = False
            raise KeyboardInterrupt


@functools.cache
def _journal_storage() -> type:
    """Optuna's ``JournalStorage`` with each of its calls shielded from :func:`interrupt` (made
    once: Optuna is imported on first use)."""
    from optuna.storages import BaseStorage, JournalStorage

    def held(method):
        @functools.wraps(method)
        def call(*args, **kwargs):
            with _interrupts_held():
                return method(*args, **kwargs)

        return call

    public = [n for n, v in vars(BaseStorage).items() if callable(v) and not n.startswith("_")]
    return type(
        "Journal",
        (JournalStorage,),
        {"__module__": __name__, **{n: held(getattr(JournalStorage, n)) for n in public}},
    )


def open_storage(url: str | None, folder: Path):
    """The study storage: ``DIR/study.log`` (Optuna's journal file, safe for several local
    workers) by default, else the database or journal file at ``url``; errors are one line
    with the password masked."""
    import optuna

    if url is None or url.startswith("journal:"):
        path = folder / JOURNAL if url is None else Path(url[len("journal:") :])
        path.parent.mkdir(parents=True, exist_ok=True)
        from optuna.storages.journal import JournalFileBackend

        return _journal_storage()(JournalFileBackend(str(path)))
    check_storage_url(url)
    shown = repr(mask_url(url))
    kwargs: dict = {"pool_pre_ping": True}  # a connection the server dropped is replaced
    driver = _driver(url)
    if driver in _TIMEOUT_DRIVERS:  # an unreachable host fails soon, not after minutes
        kwargs["connect_args"] = {"connect_timeout": CONNECT_TIMEOUT_S}
    sqlite = driver == "pysqlite"
    if sqlite:  # a worker waits for another's write instead of failing at once
        kwargs["connect_args"] = {"timeout": SQLITE_BUSY_S}
    for attempt in range(5):
        try:
            storage = optuna.storages.RDBStorage(url, engine_kwargs=kwargs)
            if sqlite:
                _serialise_sqlite(storage.engine)
            return storage
        except ImportError as exc:  # a driver that imported for the check but not here
            raise ValueError(
                f"--storage {shown}: needs a database driver ({_first_line(exc, url)})"
            ) from None
        except Exception as exc:  # a host, a password or a file not reachable
            if attempt < 4 and any(m in str(exc).lower() for m in _RACE):
                time.sleep(0.5 + attempt)  # another worker is creating the tables at this moment
                continue
            raise ValueError(
                f"--storage {shown}: cannot open the database ({_first_line(exc, url)})"
            ) from None


def _serialise_sqlite(engine) -> None:
    """Every SQLite transaction takes the write lock when it begins (``BEGIN IMMEDIATE``).
    Optuna claims a queued trial by reading it as waiting and then marking it running; SQLite
    ignores the row lock it asks for, so two workers could both claim it and train the same
    trial. Serialised, the later one reads it as running and takes the next."""
    from sqlalchemy import event

    @event.listens_for(engine, "connect")
    def _connect(dbapi_connection, record) -> None:
        dbapi_connection.isolation_level = None  # the driver's own BEGIN off: ours below

    @event.listens_for(engine, "begin")
    def _begin(connection) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE")

    engine.dispose()  # connections opened before the listeners are not reused


@contextlib.contextmanager
def storage_errors(url: str | None) -> Iterator[None]:
    """Errors raised inside come out with ``url``'s password masked: a database error (the
    server gone mid-study) as one line naming ``--storage``; any other whose text holds the
    password re-raised with it scrubbed."""
    try:
        yield
    except Exception as exc:
        if url is None:  # the journal file: nothing to mask
            raise
        from sqlalchemy.exc import SQLAlchemyError

        cause = exc
        while cause is not None and not isinstance(cause, SQLAlchemyError):
            cause = cause.__cause__  # Optuna wraps some database errors in its own
        if cause is not None:
            raise RuntimeError(
                f"--storage {mask_url(url)!r}: the database failed ({_first_line(cause, url)})"
            ) from None
        text = str(exc)
        if scrub(text, url) == text:
            raise
        clean = scrub(text, url).strip().splitlines()[0]
        try:
            again = type(exc)(clean)  # the same kind of error, for whoever catches it
        except Exception:
            again = RuntimeError(clean)
        raise again from None


__all__ = ["JOURNAL", "check_storage_url", "mask_url", "open_storage", "scrub", "storage_errors"]
