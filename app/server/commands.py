"""The runtime's command queue: any thread submits, the loop thread applies at the start of a tick."""

from __future__ import annotations

import queue
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any


class CommandQueue:
    """Callables to run in the loop thread, each with the :class:`Future` of its result."""

    def __init__(self) -> None:
        self._queue: queue.Queue[tuple[Callable[[], Any], Future]] = queue.Queue()

    def put(self, fn: Callable[[], Any]) -> Future:
        """Queue ``fn``; its result (or exception) arrives in the returned future."""
        fut: Future = Future()
        self._queue.put((fn, fut))
        return fut

    def drain(self) -> None:
        """Run everything queued so far (the loop thread, once a tick)."""
        while True:
            try:
                fn, fut = self._queue.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                fut.set_exception(exc)

    def fail_pending(self, why: str) -> None:
        """Answer everything still queued with ``RuntimeError(why)`` (the loop has stopped)."""
        while True:
            try:
                _, fut = self._queue.get_nowait()
            except queue.Empty:
                return
            if fut.set_running_or_notify_cancel():
                fut.set_exception(RuntimeError(why))
