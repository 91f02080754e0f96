"""``python -m sitepose.batch._entry ARGS``: the ``sitepose`` command, run by a batch task in its own process.

The process dies with its parent (Linux ``PR_SET_PDEATHSIG``), so a killed batch or worker leaves no task running
that could later move an output into place behind a rerun's back.
"""

from __future__ import annotations

import os
import signal
import sys


def _die_with_parent() -> None:
    parent = os.environ.get("SITEPOSE_BATCH_PARENT")
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):  # the parent died before prctl took hold
        os._exit(1)


if __name__ == "__main__":
    _die_with_parent()
    from sitepose.cli.main import app

    app(args=sys.argv[1:], prog_name="sitepose")
