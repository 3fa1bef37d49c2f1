"""``njit``: numba's, deferred to a kernel's first call.

Importing numba costs ~0.3 s, and every module with a kernel is imported before a restart's first output (the
parameters need the analysis' types), which calls no kernel. A function decorated here is a ``Kernel`` until one
of its module's kernels is first called; then every kernel of that module is handed to ``numba.njit`` (which
compiles it, or loads it from numba's cache, on its first call as usual) and put in the module's namespace in its
place, so that kernels calling kernels see numba dispatchers, as numba requires. Callers elsewhere keep the
``Kernel``, which forwards to its dispatcher.
"""

from __future__ import annotations

import threading
from typing import Any, Callable

_LOCK = threading.RLock()
_KERNELS: list[Kernel] = []  # every kernel decorated here (``materialize_all``)


class Kernel:
    """A function waiting to be given to ``numba.njit(**options)``."""

    def __init__(self, func: Callable, options: dict[str, Any]) -> None:
        self.func, self.options = func, options
        self.dispatcher: Callable | None = None
        self.__doc__, self.__name__, self.__wrapped__ = func.__doc__, func.__name__, func
        _KERNELS.append(self)

    def __call__(self, *args: Any) -> Any:
        dispatcher = self.dispatcher
        if dispatcher is None:
            dispatcher = self.compiled()
        return dispatcher(*args)

    def compiled(self) -> Callable:
        """The numba dispatcher, made now with every other kernel of the module if it is not yet."""
        with _LOCK:
            if self.dispatcher is None:
                from numba import njit as numba_njit

                namespace = self.func.__globals__
                for name, value in list(namespace.items()):
                    if isinstance(value, Kernel) and value.func.__globals__ is namespace:
                        if value.dispatcher is None:
                            value.dispatcher = numba_njit(**value.options)(value.func)
                        namespace[name] = value.dispatcher
                for name, value in list(namespace.items()):  # another module's kernels it imported: theirs
                    if isinstance(value, Kernel):
                        namespace[name] = value.compiled()
            return self.dispatcher


def materialize_all() -> None:
    """Import numba and hand every kernel to it now, on this thread (each still compiles, or loads from numba's
    cache, on its first call). The node does this once its stored outputs are out, before its threads start:
    numba's import and the dispatchers' creation then never run on two threads at once."""
    for kernel in list(_KERNELS):
        kernel.compiled()


def kernels() -> tuple[Kernel, ...]:
    """Every kernel decorated here so far (those of the modules imported)."""
    return tuple(_KERNELS)


def njit(**options: Any) -> Callable[[Callable], Kernel]:
    """``numba.njit(**options)`` at the first call of the module's kernels (keyword options only)."""
    return lambda func: Kernel(func, options)
