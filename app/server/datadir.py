"""One server per data directory: presets, trials, events and recordings are one server's."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import TextIO

from controller.errors import UsageError

LOCK_NAME = "server.lock"


def hold_data_dir(data_dir: Path) -> TextIO:
    """Take the data directory for this process (an advisory lock the kernel drops when the
    process ends, however it ends) and return the open lock file to keep.

    Raises :class:`UsageError` naming the process that holds it: two servers appending to one
    another's recordings and trials would corrupt both.
    """
    data_dir.mkdir(parents=True, exist_ok=True)
    f = (data_dir / LOCK_NAME).open("a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "another process"
        f.close()
        raise UsageError(f"the data directory {data_dir} is in use by pushlab serve (pid {holder}); "
                         "stop that server or give this one its own --data-dir") from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    return f
