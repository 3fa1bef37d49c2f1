"""The one cache policy of the core: thread-safe LRUs keyed by content, bounded by entries and by bytes.

Everything pose-independent that is worth keeping between analyses (clustering results with their per-surface
memos and their set's memo, which holds Alg. 2's per-mesh part, FCL BVHs) is kept per mesh content in a
``BoundedCache`` (MATCH's normal matching of small surface sets, which boxes of any size share, per orientation
content); nothing else in the core keeps results alive (per-result indexes are weak-keyed on the immutable
result). Sizes are estimates from the mesh's face count, so the bound holds for any mix of meshes; an object's
entries are released as soon as newer ones need the room (a removed object's mesh is no longer touched, so its
entries are the first to go). The meshes of the live scene are kept (``keep``) even beyond the bound: evicting
them would only make every analysis rebuild them.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Callable, Hashable


class BoundedCache[V]:
    def __init__(self, max_entries: int, max_bytes: int, name: str = "cache",
                 content_of: Callable[[Hashable], Hashable] = lambda key: key) -> None:
        """``content_of(key)``: the mesh content a key belongs to (what ``keep`` names)."""
        self.max_entries, self.max_bytes, self.name = max_entries, max_bytes, name
        self._items: OrderedDict[Hashable, tuple[V, int]] = OrderedDict()
        self._bytes = 0
        self._content_of = content_of
        self._kept: frozenset = frozenset()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get(self, key: Hashable, build: Callable[[], V], size: int | Callable[[V], int]) -> V:
        """The cached value for ``key``, else ``build()`` (outside the lock) stored with its estimated ``size``
        (or ``size(value)``: measured once built)."""
        with self._lock:
            found = self._items.get(key)
            if found is not None:
                self._items.move_to_end(key)
                self.hits += 1
                return found[0]
            self.misses += 1
        value = build()
        nbytes = size(value) if callable(size) else size
        with self._lock:
            if key not in self._items:
                self._items[key] = (value, nbytes)
                self._bytes += nbytes
            value = self._items[key][0]
            self._evict()
        return value

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._items

    def keep(self, contents: frozenset) -> None:
        """Never evict the entries of these mesh contents (the live scene's); the others go oldest first."""
        with self._lock:
            self._kept = frozenset(contents)
            self._evict()

    def _evict(self) -> None:
        count = len(self._items)
        if count <= self.max_entries and self._bytes <= self.max_bytes:
            return
        for key in list(self._items):  # oldest first
            if count <= self.max_entries and self._bytes <= self.max_bytes:
                break
            if self._content_of(key) in self._kept:
                continue
            _, size = self._items.pop(key)
            self._bytes -= size
            count -= 1

    def resize(self, max_entries: int | None = None, max_bytes: int | None = None) -> None:
        with self._lock:
            if max_entries is not None:
                self.max_entries = max_entries
            if max_bytes is not None:
                self.max_bytes = max_bytes
            self._evict()

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0
            self.hits = self.misses = 0

    def contents(self) -> set:
        """The mesh contents that have entries now."""
        with self._lock:
            return {self._content_of(k) for k in self._items}

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    @property
    def bytes(self) -> int:
        with self._lock:
            return self._bytes
