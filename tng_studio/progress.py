"""Progress of long CLI commands: a live bar on a terminal, plain lines in a log file.

A bar redraws itself with carriage returns, which a terminal overwrites and a log file keeps: a
redirected run would write thousands of updates on one line. So when the stream is not a terminal,
progress is written as whole lines: when a stage starts and ends, and in between at most once every
:data:`LINE_EVERY_S` seconds, and only when the figure moved.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType
from typing import Any, Protocol, TextIO

LINE_EVERY_S = 10.0


class Progress(Protocol):
    """What the CLI uses of a progress bar (tqdm's names)."""

    n: float

    def update(self, n: float = 1) -> Any: ...

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> Progress: ...

    def __exit__(self, exc_type: Any, exc: Any, tb: Any, /) -> Any: ...


class LineProgress:
    """A progress report in whole lines (see the module docstring): ``desc: 40% 12 s [postfix]``."""

    def __init__(self, total: float, desc: str, stream: TextIO, every_s: float = LINE_EVERY_S) -> None:
        self.total = total
        self.desc = desc
        self.n = 0.0
        self.postfix = ""
        self._stream = stream
        self._every_s = every_s
        self._start = time.monotonic()
        self._last_line = self._start
        self._last_text = ""
        self._closed = False
        self._write("started")

    def _percent(self) -> str:
        return f"{100.0 * self.n / self.total:3.0f}%" if self.total else f"{self.n:g}"

    def _write(self, state: str) -> None:
        elapsed = time.monotonic() - self._start
        text = f"{self.desc}: {state}" + (f" ({self.postfix})" if self.postfix else "")
        self._stream.write(f"{text}, {elapsed:.0f} s\n")
        self._stream.flush()
        self._last_text = text
        self._last_line = time.monotonic()

    def update(self, n: float = 1) -> None:
        self.n += n
        if time.monotonic() - self._last_line >= self._every_s:
            text = f"{self.desc}: {self._percent()}" + (f" ({self.postfix})" if self.postfix else "")
            if text != self._last_text:
                self._write(self._percent())

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = s

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._write(f"{self._percent()}, ended")

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def progress_bar(total: float, desc: str, bar_format: str | None = None, stream: TextIO | None = None, **tqdm_args: Any) -> Progress:
    """A tqdm bar when ``stream`` (default: standard error, where tqdm writes) is a terminal, else a
    :class:`LineProgress`."""
    out = stream if stream is not None else sys.stderr
    if out.isatty():
        from tqdm import tqdm

        bar: Progress = tqdm(total=total, desc=desc, bar_format=bar_format, file=out, **tqdm_args)
        return bar
    return LineProgress(total, desc, out)
