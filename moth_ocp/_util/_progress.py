"""One progress convention for every long job: a tqdm bar with a total and an ETA when stderr is a
terminal; plain periodic lines (every ``interval`` seconds or 10 % of the total, never a carriage
return) when it is not (a log file, a pipe, CI); nothing with ``quiet``.  One unit per bar.

``nets/_progress.py`` holds the same helper for nets, which must not import moth_ocp."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress", "progress_bar"]


def _fmt_s(s: float) -> str:
    s = max(0.0, float(s))
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class Progress:
    """Periodic plain lines: ``desc: n/total unit (p%), r unit/s, ETA t``.  Use as a context manager
    or call :meth:`close`; :meth:`update` takes the number of units just finished."""

    def __init__(self, total: int | None, desc: str, unit: str, *, file=None, interval: float = 10.0,
                 initial: int = 0):
        self.total, self.desc, self.unit = total, desc, unit
        self.file = file if file is not None else sys.stderr
        self.interval = interval
        self.n = self._start_n = int(initial)
        self._t0 = self._last_t = time.monotonic()
        self._last_decile = self._decile()
        self._closed = False

    def _decile(self) -> int:
        return int(10 * self.n / self.total) if self.total else 0

    def _line(self, final: bool = False) -> str:
        dt = time.monotonic() - self._t0
        rate = (self.n - self._start_n) / dt if dt > 0 else 0.0
        done = f"{self.n}/{self.total} {self.unit}" if self.total else f"{self.n} {self.unit}"
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        msg = f"{self.desc}: {done}{pct}, {rate:.3g} {self.unit}/s"
        if final:
            return msg + f", done in {_fmt_s(dt)}"
        if self.total and rate > 0:
            msg += f", ETA {_fmt_s((self.total - self.n) / rate)}"
        return msg

    def update(self, k: int = 1) -> None:
        self.n += int(k)
        now = time.monotonic()
        dec = self._decile()
        if self.total and self.n >= self.total:
            return  # the final line comes from close()
        if now - self._last_t >= self.interval or dec > self._last_decile:
            self._last_t, self._last_decile = now, dec
            print(self._line(), file=self.file, flush=True)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            print(self._line(final=True), file=self.file, flush=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Silent:
    n = 0

    def update(self, k: int = 1) -> None:
        self.n += int(k)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass


def progress_bar(total: int | None, desc: str, unit: str, *, quiet: bool = False, file=None,
                 interval: float = 10.0, initial: int = 0, leave: bool = True):
    """A tqdm bar on a terminal, a :class:`Progress` (plain lines) otherwise, a silent one if quiet.
    Every variant has ``update(k)``, ``close()`` and works as a context manager."""
    if quiet:
        return _Silent()
    f = file if file is not None else sys.stderr
    if getattr(f, "isatty", lambda: False)():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, file=f, initial=initial, dynamic_ncols=True,
                    leave=leave, unit_scale=bool(total and total >= 10_000))
    return Progress(total, desc, unit, file=f, interval=interval, initial=initial)
