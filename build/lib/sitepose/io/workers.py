"""Worker processes that do not outlive their parent (a ``kill -9`` of the command included)."""

from __future__ import annotations

import os
import signal
import threading
import time

__all__ = ["exit_with_parent"]


def exit_with_parent(poll_s: float = 0.5) -> None:
    """Call in a worker process (a pool initializer): the worker ends as soon as its parent is gone.

    On Linux the kernel is asked to send SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)``); a daemon
    thread also watches the parent id, for other systems and for a parent that died before the call.
    """
    parent = os.getppid()
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(poll_s)

    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
