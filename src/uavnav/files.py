"""Files that matter, written so that a kill at any moment leaves the last good version:
atomic replaces (temp file in the same folder, flush + fsync, ``os.replace``), whole CSV rows,
and checkpoints that load without unpickling arbitrary objects. The bottom of the package:
imports nothing of uavnav, and torch only inside the checkpoint functions (the Python API,
which stays light, loads this module)."""

from __future__ import annotations

import csv
import json
import math
import os
import pickle
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> Path:
    """Write a file so that a kill at any moment leaves either the old or the new version:
    ``write(fh)`` into a temp file in the same folder, flush + fsync, then ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 would hide results from the group
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """``torch.save`` atomically: a kill during the write leaves the last good checkpoint."""
    import torch

    return atomic_write(path, lambda fh: torch.save(payload, fh))


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint without unpickling arbitrary objects (``weights_only=True``)."""
    import torch

    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(4)
    except FileNotFoundError:
        raise ValueError(f"checkpoint {path}: not found") from None
    except OSError as exc:
        raise ValueError(f"checkpoint {path}: cannot be read ({exc.strerror})") from None
    if head != b"PK\x03\x04":  # torch.save writes a zip archive
        raise ValueError(
            f"checkpoint {path}: not a checkpoint (uavnav writes them as .pt files under a run "
            "folder's checkpoints/)"
        )
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise ValueError(
            f"checkpoint {path}: holds Python objects beyond tensors and plain values, which "
            "uavnav does not unpickle (it loads checkpoints with weights_only=True)"
        ) from None
    except Exception:
        raise ValueError(
            f"checkpoint {path}: damaged or cut off (not a whole checkpoint)"
        ) from None


class CsvLog:
    """Append-only CSV whose rows are written whole and flushed at once (header on creation): a
    kill leaves at most one cut-off last row, which a resume drops.

    Rows reach the disk (``fsync``) at most ``sync_every`` seconds apart, at :meth:`sync` and at
    :meth:`close`, instead of after every row (an fsync per episode slows training measurably).
    The trainers call :meth:`sync` before writing a resume checkpoint, so every row up to the
    checkpoint's episode survives a power cut too; rows after it are recomputed on resume.
    """

    def __init__(self, path: Path, fields: tuple[str, ...], sync_every: float = 1.0) -> None:
        self.path, self.fields = path, fields
        self.sync_every = sync_every
        new = not path.exists() or path.stat().st_size == 0
        self._fh = path.open("a", newline="")
        self._writer = csv.writer(self._fh)
        self._synced = -math.inf
        if new:
            self._writer.writerow(fields)
            self.sync()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow([_fmt(row[f]) for f in self.fields])
        self._fh.flush()
        if time.monotonic() - self._synced >= self.sync_every:
            self.sync()

    def sync(self) -> None:
        """Flush and fsync now."""
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._synced = time.monotonic()

    def close(self) -> None:
        if not self._fh.closed:
            self.sync()
        self._fh.close()


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    return str(value)


def json_text(obj: Any) -> str:
    """``obj`` as indented JSON with non-finite floats written as ``null`` (JSON has no NaN;
    ``json.dumps`` would write the invalid token ``NaN``)."""
    return json.dumps(_finite(obj), indent=2, allow_nan=False) + "\n"


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
