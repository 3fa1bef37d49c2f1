"""The persistent cache: analysis results on disk (``records``), shared by every node and run on this machine.

One SQLite file (``results.sqlite``) in a cache directory (the node's default: ``$ROS_HOME/gra_ros/cache``,
``~/.ros/gra_ros/cache`` without ROS_HOME). SQLite makes it safe for several nodes (and ``precompute``
processes) writing at once: WAL journaling, a busy timeout, one transaction per entry. Every entry is keyed by a
digest of what it depends on, always including ``FINGERPRINT`` (the format version and the source of the core's
algorithms: a changed algorithm never reads an older result). A value is a set of named numpy arrays (``pack``:
raw arrays under a JSON table, no pickles, so a cache file cannot run code) with its own checksum; an entry that
fails either check (or that names another key: each value holds its own) is deleted, reported through ``warn``
and recomputed by the caller. The file is bounded by ``max_bytes``: the least recently used entries go first (to
within ``USE_RESOLUTION_S``: a read rewrites the entry's row only when its last use is older). Any
SQLite error disables the store for the process (with one warning): the cache is an accelerator, never a reason
for an analysis to fail.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sqlite3
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, Protocol

import numpy as np

FORMAT_VERSION = 2  # 2: ``pack``'s own layout instead of .npz
FILE_NAME = "results.sqlite"
USE_RESOLUTION_S = 600.0  # s: an entry's last use is written again on a read only once it is this old
OPEN_RETRY_S = 30.0  # s: how long a cache that another process is creating right now is waited for
TOTAL_SQL = "SELECT COALESCE(SUM(size), 0) FROM entries"  # the stored values' bytes
OLDEST_FIRST_SQL = "SELECT key, size FROM entries ORDER BY used"  # what eviction walks


def source_fingerprint(label: str, paths: Iterable[Path]) -> str:
    """Digest of ``label`` and each file's name and bytes, in the given order: the source results come from."""
    h = hashlib.blake2b(label.encode(), digest_size=16)
    for path in paths:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


# the format version and every core module's source: the algorithms the results come from
FINGERPRINT = source_fingerprint(f"gra_ros store v{FORMAT_VERSION}",
                                 sorted(Path(__file__).resolve().parent.glob("*.py")))


def _canonical(x: object) -> object:
    """``x`` as plain Python values: numpy scalars and arrays as floats and ints, dataclasses as (name, fields), so
    equal values give equal keys whichever way they were made (np.deg2rad(30) and math.radians(30))."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return (type(x).__name__, *(_canonical(getattr(x, f.name)) for f in dataclasses.fields(x)))
    if isinstance(x, np.ndarray):
        return tuple(_canonical(v) for v in x.tolist())
    if isinstance(x, (tuple, list)):
        return tuple(_canonical(v) for v in x)
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, bool, int)):
        return x if isinstance(x, bool) else int(x)
    return x


def digest(*parts: object) -> str:
    """A key: the fingerprint and ``parts`` (frozen dataclasses, tuples, numbers, strings, bytes)."""
    h = hashlib.blake2b(FINGERPRINT.encode(), digest_size=20)
    for part in parts:
        h.update(part if isinstance(part, bytes) else repr(_canonical(part)).encode())
        h.update(b"\x00")
    return h.hexdigest()


def default_directory() -> Path:
    """$ROS_HOME/gra_ros/cache, else ~/.ros/gra_ros/cache (where ROS 2 keeps a user's logs and data)."""
    ros_home = os.environ.get("ROS_HOME")
    return (Path(ros_home) if ros_home else Path.home() / ".ros") / "gra_ros" / "cache"


PACK_MAGIC = b"GRAREC1\n"
PACK_ALIGN = 16  # bytes: every array starts on this boundary, so it is read in place, aligned


def _aligned(n: int) -> int:
    """``n`` rounded up to a multiple of PACK_ALIGN."""
    return -(-n // PACK_ALIGN) * PACK_ALIGN


def _body_start(table_size: int) -> int:
    """Where a packed record's arrays start: after the magic line, the table's size (8 bytes) and the table."""
    return _aligned(len(PACK_MAGIC) + 8 + table_size)


def pack(arrays: Mapping[str, np.ndarray]) -> bytes:
    """Named arrays as bytes: a magic line, a JSON table (name, dtype, shape, offset) and the arrays' raw bytes,
    each aligned. No object arrays, no pickles: a cache file cannot run code. (``.npz`` took 4 ms per record to
    read back, a zip member per array; this is read with one copy.)"""
    items = [(k, np.asarray(v)) for k, v in arrays.items()]  # (tobytes below is C order)
    table, offset = [], 0
    for name, a in items:
        if a.dtype.hasobject:
            raise TypeError(f"array '{name}' holds Python objects")
        offset = _aligned(offset)
        table.append([name, a.dtype.str, list(a.shape), offset])
        offset += a.nbytes
    head = json.dumps(table).encode()
    start = _body_start(len(head))
    body = bytearray(start + offset)
    body[:len(PACK_MAGIC)] = PACK_MAGIC
    body[len(PACK_MAGIC):len(PACK_MAGIC) + 8] = len(head).to_bytes(8, "little")
    body[len(PACK_MAGIC) + 8:len(PACK_MAGIC) + 8 + len(head)] = head
    for (_, a), (_, _, _, at) in zip(items, table, strict=True):
        body[start + at:start + at + a.nbytes] = a.tobytes()
    return bytes(body)


def unpack(blob: bytes) -> dict[str, np.ndarray]:
    """The arrays of ``pack``, writable, sharing one copy of ``blob`` (raises ValueError on anything else)."""
    n = len(PACK_MAGIC)
    if blob[:n] != PACK_MAGIC or len(blob) < n + 8:
        raise ValueError("not a packed record")
    size = int.from_bytes(blob[n:n + 8], "little")
    if size > len(blob) - n - 8:
        raise ValueError("truncated record table")
    table = json.loads(blob[n + 8:n + 8 + size])
    start = _body_start(size)
    data = np.frombuffer(bytearray(blob), dtype=np.uint8)  # one writable copy; the arrays are views into it
    out: dict[str, np.ndarray] = {}
    for name, dtype_str, shape, at in table:
        dtype = np.dtype(dtype_str)
        if dtype.hasobject:
            raise ValueError(f"array '{name}' holds Python objects")
        count = int(np.prod(shape, dtype=np.int64))
        end = start + at + count * dtype.itemsize
        if at < 0 or end > len(blob):
            raise ValueError(f"array '{name}' runs past the record")
        out[str(name)] = data[start + at:end].view(dtype).reshape(tuple(shape))
    return out


class RecordStore(Protocol):
    """What the analysis reads records from and writes them to: this module's DiskStore, or a run's stores in
    memory (``parallel``)."""

    def get(self, key: str) -> dict[str, np.ndarray] | None: ...

    def put(self, key: str, kind: str, arrays: Mapping[str, np.ndarray]) -> None: ...

    def drop(self, key: str, why: str) -> None: ...

    def contains(self, key: str) -> bool: ...

    @property
    def persistent(self) -> bool:
        """Whether what is put here outlives the run (records only a later run reads are not made otherwise)."""
        ...


class DiskStore:
    """Bounded, shared, crash-safe key -> arrays store (see the module docstring)."""

    persistent = True

    def __init__(self, directory: str | os.PathLike, max_bytes: int,
                 warn: Callable[[str], None] = lambda message: None) -> None:
        self.directory = Path(directory)
        self.max_bytes = int(max_bytes)
        self._warn = warn
        self._lock = threading.Lock()
        self._db: sqlite3.Connection | None = None
        self.hits = self.misses = self.writes = self.corrupt = 0
        self.use_resolution_s = USE_RESOLUTION_S
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._db = self._open()
        except (OSError, sqlite3.Error) as exc:
            self._disable(f"cannot open the result cache in {self.directory}: {exc}")

    def _open(self) -> sqlite3.Connection:
        """Connect, switch to WAL and create the table. Two processes opening a new file at once can see
        "database is locked" here even with a busy timeout (SQLite does not wait for every lock a journal-mode
        change takes): that is retried for up to OPEN_RETRY_S."""
        deadline = time.monotonic() + OPEN_RETRY_S
        while True:
            db = sqlite3.connect(self.directory / FILE_NAME, timeout=30.0, check_same_thread=False,
                                 isolation_level=None)
            try:
                db.execute("PRAGMA journal_mode=WAL")
                db.execute("PRAGMA synchronous=NORMAL")
                db.execute("CREATE TABLE IF NOT EXISTS entries (key TEXT PRIMARY KEY, kind TEXT NOT NULL, "
                           "size INTEGER NOT NULL, used REAL NOT NULL, checksum BLOB NOT NULL, value BLOB NOT NULL)")
                # the size total and the eviction's oldest-first walk read this index alone: on the table itself
                # they read a page per entry (0.6 s each for a 1.4 GB file that the OS has not cached yet)
                db.execute("CREATE INDEX IF NOT EXISTS entries_lru ON entries (used, size, key)")
                db.execute("DROP INDEX IF EXISTS entries_used")  # what this release's index replaces
                self._total = int(db.execute(TOTAL_SQL).fetchone()[0])
                return db
            except sqlite3.OperationalError as exc:
                db.close()
                if ("locked" not in str(exc) and "busy" not in str(exc)) or time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    @property
    def enabled(self) -> bool:
        return self._db is not None

    def _disable(self, why: str) -> None:
        self._db = None
        self._warn(f"{why}; continuing without the persistent cache")

    def get(self, key: str) -> dict[str, np.ndarray] | None:
        """The arrays stored under ``key``, or None (missing, corrupt: deleted and reported, or store disabled)."""
        with self._lock:
            if self._db is None:
                return None
            try:
                row = self._db.execute("SELECT kind, checksum, value, used FROM entries WHERE key = ?",
                                       (key,)).fetchone()
                if row is None:
                    self.misses += 1
                    return None
                kind, checksum, value, used = row
                try:
                    if hashlib.blake2b(value, digest_size=16).digest() != checksum:
                        raise ValueError("checksum mismatch")
                    arrays = unpack(value)
                    if str(arrays.pop("_key", "")) != key:  # an entry written for another key (moved, swapped)
                        raise ValueError("stored under another key")
                except Exception as exc:  # damaged on disk: drop it, the caller recomputes
                    self._db.execute("DELETE FROM entries WHERE key = ?", (key,))
                    self.corrupt += 1
                    self.misses += 1
                    self._warn(f"result cache entry {key[:12]} ({kind}) is corrupt ({exc}); recomputing it")
                    return None
                now = time.time()
                if now - used >= self.use_resolution_s:  # (SQLite rewrites the whole row, value and all)
                    self._db.execute("UPDATE entries SET used = ? WHERE key = ?", (now, key))
                self.hits += 1
                return arrays
            except sqlite3.Error as exc:
                self._disable(f"result cache read failed: {exc}")
                return None

    def contains(self, key: str) -> bool:
        """Whether ``key`` has an entry (not read, not checked)."""
        with self._lock:
            if self._db is None:
                return False
            try:
                return self._db.execute("SELECT 1 FROM entries WHERE key = ?", (key,)).fetchone() is not None
            except sqlite3.Error:
                return False

    def drop(self, key: str, why: str) -> None:
        """Delete an entry that decoded but does not fit what it was looked up for (reported: it is recomputed)."""
        with self._lock:
            if self._db is None:
                return
            try:
                self._db.execute("DELETE FROM entries WHERE key = ?", (key,))
            except sqlite3.Error as exc:
                self._disable(f"result cache delete failed: {exc}")
                return
            self.corrupt += 1
        self._warn(f"result cache entry {key[:12]} is unusable ({why}); recomputing it")

    def put(self, key: str, kind: str, arrays: Mapping[str, np.ndarray]) -> None:
        """Store ``arrays`` under ``key`` (replacing), then evict least recently used entries beyond the bound."""
        value = pack({**arrays, "_key": np.array(key)})
        if len(value) > self.max_bytes:
            return
        checksum = hashlib.blake2b(value, digest_size=16).digest()
        with self._lock:
            if self._db is None:
                return
            try:
                self._db.execute("INSERT OR REPLACE INTO entries VALUES (?, ?, ?, ?, ?, ?)",
                                 (key, kind, len(value), time.time(), checksum, value))
                self.writes += 1
                self._total += len(value)  # an estimate between evictions (other processes write too)
                if self._total > self.max_bytes:
                    self._evict()
            except sqlite3.Error as exc:
                self._disable(f"result cache write failed: {exc}")

    def _evict(self) -> None:
        """(lock held) When the values exceed ``max_bytes``, delete the least recently used until they fill 90 % of
        it: the scan runs once per tenth of the bound written, not on every write."""
        total = self._total = int(self._db.execute(TOTAL_SQL).fetchone()[0])
        if total <= self.max_bytes:
            return
        goal = 0.9 * self.max_bytes
        doomed = []
        for key, size in self._db.execute(OLDEST_FIRST_SQL):
            if total <= goal:
                break
            doomed.append((key,))
            total -= size
        self._db.executemany("DELETE FROM entries WHERE key = ?", doomed)
        self._total = total

    def resize(self, max_bytes: int) -> None:
        with self._lock:
            self.max_bytes = int(max_bytes)
            if self._db is not None:
                try:
                    self._evict()  # (measures the file's values first: other processes may have written)
                except sqlite3.Error as exc:
                    self._disable(f"result cache eviction failed: {exc}")

    @property
    def bytes(self) -> int:
        """Sum of the stored values' sizes."""
        with self._lock:
            if self._db is None:
                return 0
            try:
                return int(self._db.execute(TOTAL_SQL).fetchone()[0])
            except sqlite3.Error:
                return 0

    def __len__(self) -> int:
        with self._lock:
            if self._db is None:
                return 0
            return int(self._db.execute("SELECT COUNT(*) FROM entries").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None
