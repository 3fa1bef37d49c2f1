"""What the helpers' fork server (``children.helper_context``) holds before it forks an analysis worker or an
answer process: the modules they run and the kernels they call first, loaded once for all of them. Imported in
the server only, before it serves. Nothing here may stop the server: a kernel that does not load now loads in the
helper, as it did when every helper was spawned. While it imports, a thread ends the server if the node ends (the
server holds the node's stdout and stderr; it would otherwise finish importing first); the thread is gone before
the server forks anything."""

from __future__ import annotations

import atexit
import contextlib
import os
import threading

from .children import exit_with

_cancel_r, _cancel_w = os.pipe()
_watch = threading.Thread(target=exit_with, args=(os.getppid(), _cancel_r), name="gra_server_watch", daemon=True)
_watch.start()
try:
    from . import answers, parallel, proximity, touch  # noqa: F401  (imported for the helpers)

    with contextlib.suppress(Exception):
        proximity.compile_kernels()
    with contextlib.suppress(Exception):
        touch.compile_kernels()
finally:
    os.write(_cancel_w, b"x")
    _watch.join()
    os.close(_cancel_r)
    os.close(_cancel_w)

# The server ends once the node and its helpers have (it raises SystemExit): it then leaves at once instead of
# tearing down an interpreter with the core loaded (0.1-0.3 s, holding the node's terminal output open). Registered
# last, run first; the helpers it forks leave through os._exit and never run it.
atexit.register(os._exit, 0)
