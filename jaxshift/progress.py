"""A small progress bar for long work (training epochs, dataset conversion, sweeps).

Written to stderr, redrawn in place on a terminal and at most every ``interval`` seconds otherwise
(so CI logs stay short). No dependency: one obvious place for progress output in the project.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Iterable, Iterator, TypeVar

T = TypeVar("T")


class Progress:
    """``with Progress(total, "epoch 3") as bar: ... bar.update(n, loss=0.42)``."""

    def __init__(
        self,
        total: int | None,
        description: str = "",
        *,
        unit: str = "it",
        stream: IO[str] | None = None,
        interval: float | None = None,
        enabled: bool = True,
    ) -> None:
        self.total = total
        self.description = description
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.interactive = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval if interval is not None else (0.1 if self.interactive else 10.0)
        self.enabled = enabled
        self.count = 0
        self.fields: dict[str, object] = {}
        self.start = time.perf_counter()
        self._last_draw = -float("inf")

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, count: int = 1, **fields: object) -> None:
        self.count += count
        self.fields.update(fields)
        now = time.perf_counter()
        if now - self._last_draw >= self.interval:
            self._draw(now, final=False)

    def rate(self) -> float:
        elapsed = time.perf_counter() - self.start
        return self.count / elapsed if elapsed > 0 else 0.0

    def line(self) -> str:
        elapsed = time.perf_counter() - self.start
        done = f"{self.count}/{self.total}" if self.total else f"{self.count}"
        bar = ""
        if self.total:
            width = 24
            filled = int(width * min(self.count / self.total, 1.0))
            bar = "[" + "#" * filled + "." * (width - filled) + "] "
        extras = " ".join(f"{key}={_format(value)}" for key, value in self.fields.items())
        rate = self.count / elapsed if elapsed > 0 else 0.0
        text = f"{self.description} {bar}{done} {self.unit} {elapsed:.1f}s {rate:.1f} {self.unit}/s"
        return (text + " " + extras).strip()

    def _draw(self, now: float, *, final: bool) -> None:
        if not self.enabled:
            return
        self._last_draw = now
        if self.interactive:
            self.stream.write("\r\033[K" + self.line() + ("\n" if final else ""))
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        self._draw(time.perf_counter(), final=True)


def _format(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def track(items: Iterable[T], description: str = "", *, total: int | None = None, unit: str = "it") -> Iterator[T]:
    """Iterate ``items`` with a progress bar."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    with Progress(total, description, unit=unit) as bar:
        for item in items:
            yield item
            bar.update()
