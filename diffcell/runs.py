"""The run store: one directory per command run, written atomically.

Layout of a run directory (``runs/<command>-<UTC time>-<id>/`` or ``--out DIR``)::

    config.yaml      the resolved configuration
    manifest.json    versions, devices, git commit, seed, start and end time, command line
    *.json, *.csv    results
    *.png            figures

Every file is written to a temporary file in the same directory, flushed, then renamed over the
target (``os.replace``), so a crash never leaves a half-written result. One process writes into
a directory at a time: :class:`RunDir` holds an OS lock on ``.lock`` (the holder's pid in
``.lock.pid``); a second process is refused with that pid, and the lock of a process that died
goes with it.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import secrets
import subprocess
import sys
import tempfile
import weakref
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Mapping

__all__ = ["RunDir", "RunDirError", "atomic_write_bytes", "collect_manifest", "release_all", "utc_now"]


class RunDirError(Exception):
    """The run directory cannot be created or would overwrite an earlier run."""


def utc_now() -> datetime:
    return datetime.now(timezone.utc)


def _read_umask() -> int:
    """The process's umask (read by setting it, then restoring it: once, at import, before any
    thread of ours could create a file in between)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes the file 0600; a result file gets the mode any new file gets (0644
        # under the usual umask 022)
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _json_default(obj):
    try:
        import numpy as np

        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, np.generic):
            return obj.item()
    except ImportError:  # pragma: no cover
        pass
    if hasattr(obj, "__array__"):
        import numpy as np

        return np.asarray(obj).tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


def _git_commit(cwd: Path) -> dict[str, Any] | None:
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                                text=True, timeout=5)
        if commit.returncode != 0:
            return None
        status = subprocess.run(["git", "status", "--porcelain"], cwd=cwd, capture_output=True,
                                text=True, timeout=5)
        return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return None


def collect_manifest(seed: int | None = None) -> dict[str, Any]:
    """Versions (diffcell, jax, jaxlib, mujoco, numpy), devices, git commit, platform."""
    from importlib.metadata import PackageNotFoundError, version

    versions = {}
    for name in ("diffcell", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    try:
        import jax

        devices = [f"{d.platform}:{d.device_kind}" for d in jax.devices()]
        x64 = bool(jax.config.read("jax_enable_x64"))
    except Exception as exc:  # a broken accelerator plugin must not lose the run
        devices, x64 = [f"unavailable: {exc}"], None
    source_dir = Path(__file__).resolve().parent.parent
    return {
        "versions": versions,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "devices": devices,
        "jax_enable_x64": x64,
        "git": _git_commit(source_dir),
        "command_line": sys.argv,
        "seed": seed,
    }


def _make_dir(path: Path) -> Path:
    """Create the directory ``path`` (and parents); a clear RunDirError when it cannot be one."""
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"{path}: cannot create run directory ({exc})") from None
    return path


def _take_lock(path: Path):
    """One writer per run directory: an OS lock on ``<dir>/.lock`` (``filelock``: ``flock``,
    released by the OS when the holder ends, so a dead process's lock is simply taken over),
    the holder's pid in ``<dir>/.lock.pid``. Returns the held lock.

    Raises:
      RunDirError: another live process holds it (its pid named).
    """
    from filelock import FileLock, Timeout

    lock = FileLock(str(path / ".lock"), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        try:
            holder = (path / ".lock.pid").read_text(encoding="utf-8").strip() or "unknown"
        except OSError:
            holder = "unknown"
        raise RunDirError(f"{path}: another diffcell process (pid {holder}) is writing into this "
                          "directory; wait for it to end or choose another --out") from None
    except OSError as exc:
        raise RunDirError(f"{path}: cannot lock the run directory ({exc})") from None
    atomic_write_bytes(path / ".lock.pid", str(os.getpid()).encode())
    return lock


class RunDir:
    """A run directory; create with :meth:`create` or :meth:`resume`. The object holds the
    directory's lock (one writer per directory) while it lives."""

    def __init__(self, path: Path, command: str):
        self.path = Path(path)
        self.command = command
        self.started = utc_now()
        self._lock = _take_lock(self.path)
        _HELD.add(self)

    def release(self) -> None:
        """Give the directory's lock back (it also goes when the process ends)."""
        self._lock.release(force=True)
        _HELD.discard(self)


    @classmethod
    def create(cls, command: str, out: str | Path | None = None, root: str | Path = "runs") -> "RunDir":
        """New run directory ``root/<command>-<UTC time>-<id>`` or ``out``.

        Raises:
          RunDirError: ``out`` exists and already holds a run (a ``manifest.json``), or cannot
            be created.
        """
        if out is None:
            stamp = utc_now().strftime("%Y%m%dT%H%M%SZ")
            path = Path(root) / f"{command}-{stamp}-{secrets.token_hex(3)}"
        else:
            path = Path(out)
            if (path / "manifest.json").exists():
                raise RunDirError(f"{path}: already holds a run (manifest.json); choose another --out")
        return cls(_make_dir(path), command)

    @classmethod
    def resume(cls, command: str, path: str | Path) -> "RunDir":
        """Open ``path`` to continue a resumable run of ``command`` (a sweep), creating it if
        needed.

        Raises:
          RunDirError: ``path`` holds a run of another command, or cannot be created.
        """
        path = Path(path)
        manifest = path / "manifest.json"
        if manifest.exists():
            try:
                previous = json.loads(manifest.read_text(encoding="utf-8")).get("command")
            except (OSError, ValueError):
                previous = None
            if previous != command:
                raise RunDirError(f"{path}: holds a {previous or 'unknown'} run, not a {command} run; "
                                  "choose another --out")
        return cls(_make_dir(path), command)

    def file(self, name: str) -> Path:
        return self.path / name

    def write_bytes(self, name: str, data: bytes) -> Path:
        atomic_write_bytes(self.file(name), data)
        return self.file(name)

    def write_text(self, name: str, text: str) -> Path:
        return self.write_bytes(name, text.encode("utf-8"))

    def write_json(self, name: str, obj: Any) -> Path:
        return self.write_text(name, json.dumps(obj, indent=2, default=_json_default) + "\n")

    def write_csv(self, name: str, rows: Iterable[Mapping[str, Any]]) -> Path:
        rows = list(rows)
        buf = io.StringIO()
        if rows:
            writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()), lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
        return self.write_text(name, buf.getvalue())

    def save_figure(self, name: str, figure, dpi: int = 120) -> Path:
        """Save a matplotlib figure as PNG (atomically) and close it."""
        from diffcell.plots import png_bytes

        return self.write_bytes(name, png_bytes(figure, dpi=dpi))

    def write_manifest(self, seed: int | None = None, status: str = "completed",
                       extra: Mapping[str, Any] | None = None) -> Path:
        manifest = collect_manifest(seed)
        manifest.update({
            "command": self.command,
            "status": status,
            "start_time": self.started.isoformat(),
            "end_time": utc_now().isoformat(),
        })
        if extra:
            manifest.update(extra)
        return self.write_json("manifest.json", manifest)
_HELD: "weakref.WeakSet[RunDir]" = weakref.WeakSet()


def release_all() -> None:
    """Give back every run directory's lock this process holds (a command that stops early: the
    CLI's error exit, so that a caller in the same process can write there next)."""
    for run in list(_HELD):
        run.release()


