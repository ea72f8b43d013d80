"""Text for people on a terminal or a pipe: the rich console that progress lines and tables
are printed to, and :class:`StepProgress`, the progress display of long runs (rich is imported
inside the functions)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

__all__ = ["PIPE_WIDTH", "PROGRESS_WIDTH", "StepProgress", "console", "duration_text"]

#: Columns of the console when the output is not a terminal (a pipe, a file, a CI log): rich
#: would otherwise assume 80 and cut tables short with "…".
PIPE_WIDTH = 160
#: Columns a progress display needs at most, on a terminal and on a pipe: it fits an 80-column
#: terminal (the bar, then its status on a line of its own).
PROGRESS_WIDTH = 79
#: On a pipe, a progress line at least this often while reports come [s] (besides every tenth).
PIPE_EVERY_S = 60.0


def duration_text(seconds: float, digits: int = 1) -> str:
    """A duration for people: ``12.3 s`` under two minutes (``digits`` decimals), ``4.5 min``,
    ``1.25 h``."""
    if seconds < 120.0:
        return f"{seconds:.{digits}f} s"
    if seconds < 7200.0:
        return f"{seconds / 60.0:.1f} min"
    return f"{seconds / 3600.0:.2f} h"


def console(stderr: bool = False) -> Any:
    """A ``rich.console.Console`` on stdout (or stderr) that keeps lines whole when piped."""
    from rich.console import Console

    out = Console(stderr=stderr)
    return out if out.is_terminal else Console(stderr=stderr, width=PIPE_WIDTH)


class StepProgress:
    """The one progress display of headway's long commands (simulate, optimize, train,
    reproduce, paradox, the GIF of a map): progress of a job of known length on stderr, shown
    only when the job is expected to take more than ``show_after_s`` seconds (0: always): a
    rich bar on a terminal; on a pipe (a log file, CI) one whole line at every tenth of the
    job and at least every :data:`PIPE_EVERY_S` seconds (none once the time left is under half
    a second) and one at the end. Either way it fits :data:`PROGRESS_WIDTH` columns: a
    ``status`` (e.g. the last evaluation) goes on a line of its own below the bar, or on a pipe
    after the progress line whenever it changed.

    Call it as ``progress(done, total)`` (e.g. the ``progress`` callback of
    :func:`headway.core.simulation.dynamics.rollout`); use it as a context manager so that the bar
    is closed. The expected duration and the time left are projected from the rate since the first
    report, which leaves out the start-up of the first chunk (loading the compiled kernel, or
    compiling it on the first run after an install).

    Args:
        label: what is running (``"simulate"``).
        unit: what ``done`` counts (``"steps"``).
        show_after_s: the expected duration above which progress is shown [s].
        clock: seconds since an arbitrary origin (for tests).
        out: the rich console (default :func:`console` on stderr).
        waiting_note: printed once (after the label) if the first report has not come
            ``show_after_s`` seconds of wall time after entering the context, e.g. why the
            start can be slow.
    """

    def __init__(self, label: str, unit: str = "steps", show_after_s: float = 3.0,
                 clock: Callable[[], float] = time.monotonic, out: Any = None,
                 waiting_note: str | None = None) -> None:
        self.label = label
        self.unit = unit
        self.show_after_s = show_after_s
        self.waiting_note = waiting_note
        self._clock = clock
        self._out = out
        self._out_lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._t0 = clock()
        self._first: tuple[float, int] | None = None
        self._bar: Any = None
        self._task: Any = None
        self._shown = False
        self._next_tenth = 1
        self._last_line_at = -math.inf
        self._status = ""
        self._status_printed = ""

    def restart(self) -> None:
        """Start the clock now (for a stage that waits for an earlier one)."""
        self._t0 = self._clock()

    @property
    def status(self) -> str:
        """A short text shown with the progress (one line, cut to :data:`PROGRESS_WIDTH`)."""
        return self._status

    @status.setter
    def status(self, text_: str) -> None:
        self._status = " ".join(str(text_).split())

    @property
    def shown(self) -> bool:
        """Whether the progress has been shown."""
        return self._shown

    def __call__(self, done: int, total: int) -> None:
        now = self._clock()
        if self._first is None:
            self._first = (now, done)
            self._cancel_timer()
        if not self._shown and not self._expected_long(now, done, total):
            return
        if not self._shown:
            self._start(total)
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=total)
        else:
            self._print_line(now, done, total)

    def _seconds_left(self, now: float, done: int, total: int) -> float | None:
        """The time left at the rate since the first report [s]; None before there is one."""
        assert self._first is not None
        t1, d1 = self._first
        if done <= d1 or now <= t1:
            return None
        return (total - done) * (now - t1) / (done - d1)

    def _expected_long(self, now: float, done: int, total: int) -> bool:
        elapsed = now - self._t0
        if elapsed >= self.show_after_s:
            return True
        left_s = self._seconds_left(now, done, total)
        return left_s is not None and elapsed + left_s > self.show_after_s

    def _console(self) -> Any:
        # Also called from the waiting note's timer thread.
        with self._out_lock:
            if self._out is None:
                self._out = console(stderr=True)
            return self._out

    def _note_waiting(self) -> None:
        self._console().print(f"{self.label}: {self.waiting_note}", markup=False,
                              highlight=False)

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _start(self, total: int) -> None:
        self._shown = True
        out = self._console()
        if not out.is_terminal:
            return
        from rich.progress import (
            BarColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        from rich.text import Text

        status = self

        class _Bar(Progress):
            def get_renderables(self) -> Any:
                yield from super().get_renderables()
                if status.status:
                    yield Text("  " + status.status, no_wrap=True, overflow="ellipsis")

        self._bar = _Bar(
            TextColumn(f"[bold]{self.label}[/bold]"), BarColumn(bar_width=16),
            TextColumn(f"{{task.completed:,.0f}}/{{task.total:,.0f}} {self.unit}"),
            TimeElapsedColumn(), TimeRemainingColumn(), console=out, transient=False,
            expand=False,
        )
        self._task = self._bar.add_task(self.label, total=total)
        self._bar.start()

    def _print_line(self, now: float, done: int, total: int) -> None:
        elapsed = now - self._t0
        if done >= total:
            if self._next_tenth > 10:  # said already
                return
            self._say(f"{self.label}: done, {total:,} {self.unit} in {duration_text(elapsed)}")
            self._say_status()
            self._next_tenth = 11
            return
        tenth = 10 * done // max(total, 1)
        if tenth < self._next_tenth and now - self._last_line_at < PIPE_EVERY_S:
            return
        left = ""
        left_s = self._seconds_left(now, done, total)
        if left_s is not None:  # None at the first report: no rate yet
            if left_s < 0.5:  # as good as done (after a slow start): the last line says so
                return
            left = f", about {duration_text(left_s, digits=0)} left"
        self._next_tenth = max(self._next_tenth, tenth + 1)
        self._last_line_at = now
        self._say(f"{self.label}: {100 * done // max(total, 1):3d}% ({done:,} of {total:,} "
                  f"{self.unit}), {duration_text(elapsed)}{left}")
        self._say_status()

    def _say(self, line: str) -> None:
        self._out.print(line[:PROGRESS_WIDTH], markup=False, highlight=False, soft_wrap=True)

    def _say_status(self) -> None:
        if self._status and self._status != self._status_printed:
            self._say(f"  {self._status}")
            self._status_printed = self._status

    def close(self) -> None:
        """Stop the bar (its last state stays on the terminal) and the waiting note's timer."""
        self._cancel_timer()
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

    def __enter__(self) -> StepProgress:
        if self.waiting_note is not None and self._first is None:
            self._timer = threading.Timer(self.show_after_s, self._note_waiting)
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
