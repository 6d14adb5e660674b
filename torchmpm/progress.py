"""A minimal text progress bar for long rollouts and optimisations (no tqdm dependency)."""
from __future__ import annotations

import sys
import time
from typing import Iterable, Iterator, Optional, TextIO, TypeVar

__all__ = ["ProgressBar", "progress"]

T = TypeVar("T")


def _fmt_time(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def _fmt_value(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


class ProgressBar:
    """Single-line progress bar written to a stream (stderr by default).

    Args:
        total: number of expected updates, or None when unknown (then only the
            count, rate and elapsed time are shown).
        desc: label printed before the bar.
        stream: where to write; defaults to ``sys.stderr``.
        enabled: True shows progress: a redrawn bar on a TTY, plain lines (one per
            tenth of ``total``, or every ``plain_interval`` seconds without a total)
            elsewhere, so a log or a notebook cell still shows it; False shows nothing;
            None (default) shows the bar only on a TTY, so logs and CI stay clean.
        width: characters of the bar itself.
        min_interval: seconds between redraws, so a fast loop is not slowed by printing.
        plain_interval: seconds between plain lines without a total.

    Use as a context manager or call :meth:`close`; :meth:`update` advances it and
    can show extra ``key=value`` fields (e.g. the current loss).
    """

    def __init__(self, total: Optional[int] = None, desc: str = "", *, stream: Optional[TextIO] = None,
                 enabled: Optional[bool] = None, width: int = 30, min_interval: float = 0.1,
                 plain_interval: float = 10.0) -> None:
        self.total = total
        self.desc = desc
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        tty = bool(isatty and isatty())
        self.enabled = tty if enabled is None else bool(enabled)
        #: Plain lines instead of a redrawn bar (asked for, but not a terminal).
        self.plain = self.enabled and not tty
        self.plain_interval = plain_interval
        self._next_tenth = 1
        self.width = width
        self.min_interval = min_interval
        self.n = 0
        self.postfix: dict = {}
        self._start = time.perf_counter()
        self._last_draw = -float("inf")
        self._closed = False
        self._last_len = 0

    def update(self, n: int = 1, **postfix: object) -> None:
        """Advance by ``n`` and optionally set fields shown after the bar."""
        self.n += n
        if postfix:
            self.postfix.update(postfix)
        now = time.perf_counter()
        if self.plain:
            self._plain_line(now)
        elif self.enabled and (now - self._last_draw >= self.min_interval or
                               (self.total is not None and self.n >= self.total)):
            self._draw(now)

    def _plain_line(self, now: float, final: bool = False) -> None:
        # A whole line per tenth of the total (or per plain_interval without one), never a carriage return.
        if self.total:
            tenth = int(10 * min(self.n, self.total) // self.total)
            if tenth < self._next_tenth and not final:
                return
            self._next_tenth = tenth + 1
        elif not final and now - self._last_draw < self.plain_interval:
            return
        self.stream.write(self.render(now) + "\n")
        self.stream.flush()
        self._last_draw = now

    def set_postfix(self, **postfix: object) -> None:
        """Set the ``key=value`` fields shown after the bar without advancing."""
        self.postfix.update(postfix)

    def render(self, now: Optional[float] = None) -> str:
        """The text of the bar as it would be drawn now (without carriage return)."""
        now = time.perf_counter() if now is None else now
        elapsed = now - self._start
        rate = self.n / elapsed if elapsed > 0 else 0.0
        head = f"{self.desc}: " if self.desc else ""
        if self.total:
            frac = min(self.n / self.total, 1.0)
            filled = int(round(frac * self.width))
            bar = "#" * filled + "-" * (self.width - filled)
            eta = (self.total - self.n) / rate if rate > 0 else 0.0
            text = (f"{head}{frac * 100:3.0f}% |{bar}| {self.n}/{self.total} "
                    f"[{_fmt_time(elapsed)}<{_fmt_time(eta)}, {rate:.3g} it/s]")
        else:
            text = f"{head}{self.n} [{_fmt_time(elapsed)}, {rate:.3g} it/s]"
        if self.postfix:
            text += " " + ", ".join(f"{k}={_fmt_value(v)}" for k, v in self.postfix.items())
        return text

    def _draw(self, now: float) -> None:
        text = self.render(now)
        # Pad with spaces so a shorter line fully overwrites the previous one.
        pad = " " * max(0, self._last_len - len(text))
        self.stream.write("\r" + text + pad)
        self.stream.flush()
        self._last_len = len(text)
        self._last_draw = now

    def close(self) -> None:
        """Draw the final state and end the line (no-op when disabled or already closed)."""
        if self._closed:
            return
        self._closed = True
        if self.plain:
            if self.total is None or self._next_tenth <= 10:
                self._plain_line(time.perf_counter(), final=True)
        elif self.enabled:
            self._draw(time.perf_counter())
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self) -> "ProgressBar":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress(iterable: Iterable[T], total: Optional[int] = None, desc: str = "",
             enabled: Optional[bool] = None, stream: Optional[TextIO] = None) -> Iterator[T]:
    """Iterate over ``iterable`` while showing a :class:`ProgressBar` (``for i in progress(range(n))``)."""
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    with ProgressBar(total, desc, enabled=enabled, stream=stream) as bar:
        for item in iterable:
            yield item
            bar.update()
