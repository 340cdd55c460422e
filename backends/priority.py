"""A session's CPU share on Linux with autogroup scheduling.

With ``kernel.sched_autogroup_enabled = 1`` (the default of most distribution kernels, and of
this machine's) the scheduler first shares the CPU between *sessions* and only then between the
threads of one session. A thread's nice value then puts it ahead of the other threads of its
own session only: a browser that its launcher started in a session of its own (Playwright
does), or a compiler in another terminal, gets as much CPU as the whole server. Measured with
``pushlab bench server --soak 120 --dashboard on`` (headless Chromium rendering the dashboard in
software beside the server): 428 ticks over 20 ms with the browser's session at nice 0, 4 with
it at 19.

So a process that runs a real-time loop raises its session's group too, where it may (root, or
``CAP_SYS_NICE``) and where it leads its session (``setsid``, or a launcher that starts it in a
new session), so that nothing else is raised with it: a ``pushlab serve`` typed in a terminal
shares the shell's session and leaves it alone.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger("pushlab.priority")

AUTOGROUP = Path("/proc/self/autogroup")
ENABLED = Path("/proc/sys/kernel/sched_autogroup_enabled")


def autogroup_nice() -> int | None:
    """This session's group nice value, or None without autogroup scheduling."""
    try:
        if ENABLED.read_text().strip() != "1":
            return None
        return int(AUTOGROUP.read_text().split("nice")[1])
    except (OSError, IndexError, ValueError):
        return None


def set_session_priority(nice: int) -> bool:
    """Set this session's group to ``nice`` if this process leads its session and may; True if
    the group now has it. Lowering (a larger value) is always allowed; raising needs the right."""
    current = autogroup_nice()
    if current is None:
        return False
    if current == nice:
        return True
    try:
        if os.getsid(0) != os.getpid():
            log.info("sharing a session (nice %d) with other processes: start pushlab with setsid to give its "
                     "loop priority over other sessions too", current)
            return False
        AUTOGROUP.write_text(str(nice))
    except OSError as exc:
        log.info("session priority kept at nice %d (could not set %d: %s)", current, nice, exc)
        return False
    return True


NICE = -10
"""The bus and simulation threads' nice value where allowed (root): a real robot's servos answer
whatever else the host computer runs, so the virtual robot's threads go ahead of other work."""


def ahead_of_other_work(run: Callable[[], None]) -> Callable[[], None]:
    """``run`` in a thread that first raises its own priority to :data:`NICE` (Linux sets nice per
    thread; without the right to, it runs as it is)."""

    def thread() -> None:
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)
        run()

    return thread
