"""Which kind of port a bus is on, and the timings that follow from it."""

from __future__ import annotations

import os
import stat

PTY_SETUP_PATIENCE_S = 1.0
"""How long a set-up ping or write keeps trying on a pseudo-terminal [s]."""

FIRST_ANSWER_S = 2.0
"""How long the bus check waits for the first device's answer [s]."""

PTY_LATENCY_TIMER_MS = 16.0
"""The latency timer on a pseudo-terminal (dynamixel-sdk's default): replies are awaited 34 ms."""


def is_pseudo_terminal(port: str) -> bool:
    """Whether ``port`` is the slave side of a pseudo-terminal (Linux majors 136-143), as the
    virtual robot's is, rather than a serial adapter."""
    try:
        st = os.stat(port)
    except OSError:
        return False
    return stat.S_ISCHR(st.st_mode) and 136 <= os.major(st.st_rdev) <= 143
