"""Text for people on a terminal or a pipe: the rich console that progress lines and tables
are printed to, and :class:`StepProgress`, the progress display of long runs (rich is imported
inside the functions)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

__all__ = ["PIPE_WIDTH", "StepProgress", "console"]

#: Columns of the console when the output is not a terminal (a pipe, a file, a CI log): rich
#: would otherwise assume 80 and cut progress lines short with "…".
PIPE_WIDTH = 160


def console(stderr: bool = False) -> Any:
    """A ``rich.console.Console`` on stdout (or stderr) that keeps lines whole when piped."""
    from rich.console import Console

    out = Console(stderr=stderr)
    return out if out.is_terminal else Console(stderr=stderr, width=PIPE_WIDTH)


class StepProgress:
    """Progress of a job of known length on stderr, shown only when the job is expected to take
    more than ``show_after_s`` seconds: a rich bar on a terminal; on a pipe (a log file, CI) one
    whole line at every tenth of the job (none once the time left is under half a second)
    and one at the end.

    Call it as ``progress(done, total)`` (e.g. the ``progress`` callback of
    :func:`headway.core.dynamics.rollout`); use it as a context manager so that the bar is
    closed. The expected duration and the time left are projected from the rate since the
    first report, which leaves out the start-up of the first chunk (loading the compiled
    kernel, or compiling it on the first run after an install).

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

        self._bar = Progress(
            TextColumn(f"[bold]{self.label}[/bold]"), BarColumn(),
            TextColumn(f"{{task.completed:,.0f}}/{{task.total:,.0f}} {self.unit}"),
            TimeElapsedColumn(), TimeRemainingColumn(), console=out, transient=False,
        )
        self._task = self._bar.add_task(self.label, total=total)
        self._bar.start()

    def _print_line(self, now: float, done: int, total: int) -> None:
        elapsed = now - self._t0
        if done >= total:
            self._out.print(f"{self.label}: done, {total:,} {self.unit} in {elapsed:.1f} s",
                            markup=False, highlight=False)
            self._next_tenth = 11
            return
        tenth = 10 * done // max(total, 1)
        if tenth < self._next_tenth:
            return
        self._next_tenth = tenth + 1
        left = ""
        left_s = self._seconds_left(now, done, total)
        if left_s is not None:  # None at the first report: no rate yet
            if left_s < 0.5:  # as good as done (after a slow start): the last line says so
                return
            left = f", about {left_s:.0f} s left"
        self._out.print(f"{self.label}: {100 * done // total:3d}% ({done:,} of {total:,} "
                        f"{self.unit}), {elapsed:.1f} s{left}", markup=False, highlight=False)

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
