"""Progress reporting for the pipeline's stages: rich progress bars with ETA, or nothing (`--quiet`)."""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

T = TypeVar("T")


class Progress:
    """One bar per stage; `track` wraps an iterable, `stage` times a block without a bar."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self._rich = None
        if enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as RichProgress

            self._rich = RichProgress(
                TextColumn("[bold]{task.description:<28}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                transient=False,
                console=Console(stderr=True),  # stdout carries results (`--json` output stays parseable)
            )

    def __enter__(self) -> Progress:
        if self._rich is not None:
            self._rich.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._rich is not None:
            self._rich.stop()

    def track(self, items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
        if self._rich is None:
            yield from items
            return
        if total is None and hasattr(items, "__len__"):
            total = len(items)  # type: ignore[arg-type]
        task = self._rich.add_task(description, total=total)
        for item in items:
            yield item
            self._rich.advance(task)
        self._rich.update(task, completed=total if total is not None else None)

    def callback(self, description: str, total: int):
        """A `(done, total)` callable for library functions that report their own progress."""
        if self._rich is None:
            return lambda done, total=total: None
        task = self._rich.add_task(description, total=total)
        return lambda done, total=total: self._rich.update(task, completed=done, total=total)

    def print(self, text: str) -> None:
        if self._rich is not None:
            self._rich.console.print(text)


@contextmanager
def timed(timings: dict[str, float], name: str):
    """Add the block's wall time (s) to `timings[name]`."""
    start = time.perf_counter()
    try:
        yield
    finally:
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - start
