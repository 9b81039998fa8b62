"""Progress of one long task: a tqdm bar on a terminal, plain lines anywhere else.

A bar redraws itself with carriage returns many times a second; redirected to a file or a pipe
those redraws fill the log and read as one endless line. So where the stream is not a terminal
the same updates print one plain line every `interval` seconds (flushed, so `tail -f` and CI logs
see it at once) and a last line when the task closes, e.g.

    fit room: 45% step 340/1500, 24/54 s, psnr=18.20

A task bounded by a seconds budget as well as a count (a fit with `--seconds`, training with a
time budget) shows both, and its percentage is that of whichever is further spent: the one that
will stop it. A fit its seconds stop thus ends at 100 %, not at the share of its steps it got to.
"""
from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator

from common.errors import UserError

INTERVAL = 10.0        # seconds between plain lines, unless $NSF_PROGRESS_SECONDS says otherwise
BAR_STEPS = 1000       # resolution of a terminal bar showing the share of a seconds budget
REDRAW = 0.1           # seconds between redraws of such a bar


def is_terminal(stream) -> bool:
    """True when `stream` is an interactive terminal (where a redrawn bar reads well)."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:                                   # a closed stream
        return False


def default_interval() -> float:
    """Seconds between plain lines: $NSF_PROGRESS_SECONDS (0: a line per update) or INTERVAL."""
    text = os.environ.get("NSF_PROGRESS_SECONDS", "").strip()
    if not text:
        return INTERVAL
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0 <= value < float("inf"):
        raise UserError(f"NSF_PROGRESS_SECONDS={text}: give the seconds between progress lines, a number >= 0")
    return value


def _count(n: int, scale: bool) -> str:
    """n as it is, or with a k / M / G suffix when `scale` (pixel counts)."""
    if scale:
        for size, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
            if abs(n) >= size:
                return f"{n / size:.1f}{suffix}"
    return str(n)


def _clock(spent: float, budget: float | None = None) -> str:
    """Seconds (minutes from two minutes on), against a budget when there is one."""
    longest = max(spent, budget or 0.0)
    if longest >= 120:
        return f"{spent / 60:.1f}/{budget / 60:.1f} min" if budget else f"{spent / 60:.1f} min"
    return f"{spent:.0f}/{budget:.0f} s" if budget else f"{spent:.0f} s"


class Progress:
    """One task's progress: `update` it as work is done, `close` it at the end (or use it as a
    context manager, or wrap an iterable with `iterate`).

    desc: what the task is (the line's start); total: the count that ends it (None: unknown);
    unit: what is counted (singular: "step", "view"); initial: already done (a resumed task);
    seconds: a time budget that may end it first (seconds; None: none); since: time.monotonic()
    when that budget began to count (default: now); spent: seconds of it already used, for a task
    that counts its own seconds and reports them with `update(spent=...)`; enabled: False shows
    nothing; interval: seconds between plain lines (default: `default_interval()`); stream: where
    it writes (default stderr, as tqdm); scale: counts with k / M suffixes.
    """

    def __init__(self, desc: str, total: int | None = None, unit: str = "it", *, initial: int = 0,
                 seconds: float | None = None, since: float | None = None, spent: float | None = None,
                 enabled: bool = True, interval: float | None = None,
                 stream=None, scale: bool = False) -> None:
        self.desc, self.total, self.unit, self.done = desc, total, unit, initial
        self.seconds = seconds if seconds and seconds > 0 else None
        self.enabled, self.scale = enabled, scale
        self.interval = default_interval() if interval is None else interval
        self.stream = sys.stderr if stream is None else stream
        self.figures: dict[str, object] = {}
        self.printed = self.drawn = time.monotonic()
        self.started = self.printed if since is None else since
        self.last_line = ""
        self.spent_override = spent
        self.closed = not enabled
        self.bar = None
        if enabled and is_terminal(self.stream):
            from tqdm import tqdm
            if self.seconds is None:
                self.bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, unit_scale=scale, file=self.stream)
            else:
                # the counts go in the unit field: tqdm puts a comma before a postfix
                self.bar = tqdm(total=BAR_STEPS, desc=desc, unit="", file=self.stream,
                                bar_format="{desc}: {percentage:3.0f}%|{bar}| {unit}")
                self._draw(force=True)

    # -- state -----------------------------------------------------------------------------------

    @property
    def spent(self) -> float:
        """Seconds counted against the budget: what the task reported (`update(spent=...)`), else
        the wall time since it began."""
        return time.monotonic() - self.started if self.spent_override is None else self.spent_override

    def fraction(self) -> float | None:
        """The share done of the budget that decides (the further spent), in [0, 1]; None when
        there is neither a total nor a seconds budget."""
        shares = [self.done / self.total] if self.total else []
        shares += [self.spent / self.seconds] if self.seconds else []
        return min(1.0, max(shares)) if shares else None

    def counts(self) -> str:
        """'step 340/1500, 24/54 s, psnr=18.20': done of the total, the seconds, the figures."""
        count = f"{self.unit} {_count(self.done, self.scale)}" + (f"/{_count(self.total, self.scale)}" if self.total else "")
        return ", ".join([count, _clock(self.spent, self.seconds)] + [f"{k}={v}" for k, v in self.figures.items()])

    def line(self) -> str:
        """The plain line of the current state."""
        share = self.fraction()
        return f"{self.desc}:" + (f" {share:.0%}" if share is not None else "") + f" {self.counts()}"

    # -- updates ---------------------------------------------------------------------------------

    def update(self, n: int = 1, *, at: int | None = None, total: int | None = None, spent: float | None = None,
               **figures) -> None:
        """n more done (or `at` done in all); a new `total` when the plan changed; `spent`: the
        seconds the task counts against its budget when not its wall time (e.g. training time);
        figures: name=value pairs shown after the counts (values as they should read)."""
        if self.closed:
            return
        self.done = at if at is not None else self.done + n
        if total is not None:
            self.total = total
        if spent is not None:
            self.spent_override = spent
        self.figures.update(figures)
        if self.bar is not None:
            self._draw()
        elif time.monotonic() - self.printed >= self.interval:
            self._print()

    def set(self, **figures) -> None:
        """Figures (name=value) to show from the next update on."""
        self.figures.update(figures)

    def note(self, text: str) -> None:
        """A line of its own (a stage begins, a count is known), above the bar on a terminal."""
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        """The last state: the bar left as it ends, or the last plain line."""
        if self.closed:
            return
        if self.bar is not None:
            self._draw(force=True)
            self.bar.close()
        elif self.line() != self.last_line:             # not the line just printed again
            self._print()
        self.closed = True

    def iterate(self, items: Iterable) -> Iterator:
        """Each of `items`, counting one done after each; closes once all are done (a loop left
        by an error shows no last line, which would come after the error's, when the generator
        is collected)."""
        for item in items:
            yield item
            self.update()
        self.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- output ----------------------------------------------------------------------------------

    def _print(self) -> None:
        self.last_line = self.line()
        print(self.last_line, file=self.stream, flush=True)
        self.printed = time.monotonic()

    def _draw(self, force: bool = False) -> None:
        bar = self.bar
        if self.seconds is None:                         # tqdm's own bar: counts, rate and ETA
            if self.total != bar.total:
                bar.total = self.total
            bar.set_postfix_str(", ".join(f"{k}={v}" for k, v in self.figures.items()), refresh=False)
            bar.update(self.done - bar.n)
            if force:
                bar.refresh()
            return
        now = time.monotonic()
        if not force and now - self.drawn < REDRAW:
            return
        bar.n = round(BAR_STEPS * (self.fraction() or 0.0))
        bar.unit = self.counts()
        bar.refresh()
        self.drawn = now
