"""A progress bar with the time left, for long commands writing to a terminal."""

from __future__ import annotations

import sys
from types import TracebackType

from tqdm import tqdm


class Progress:
    """``progress(done, total)`` callbacks drawn as a tqdm bar on standard error.

    Quiet when ``enabled`` is false (``--json``) or standard error is not a terminal, so piped
    and CI output stays clean.
    """

    def __init__(self, what: str, *, enabled: bool = True, unit: str = "push") -> None:
        self.what = what
        self.unit = unit
        self.enabled = enabled and sys.stderr.isatty()
        self._bar: tqdm | None = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self._bar is None:
            self._bar = tqdm(total=total, desc=self.what, unit=self.unit, file=sys.stderr, dynamic_ncols=True)
        self._bar.total = total
        self._bar.n = done
        self._bar.refresh()

    def log(self, message: str) -> None:
        """A line on standard error, above the bar when there is one."""
        if self._bar is not None:
            self._bar.write(message, file=sys.stderr)
        else:
            print(message, file=sys.stderr)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.close()
