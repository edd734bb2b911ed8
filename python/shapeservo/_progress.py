"""The package's progress bars: tqdm's, without the monitor thread tqdm starts with its first bar.

That thread outlives every bar (it sleeps and wakes to check for stalled ones), and a process with a
thread besides its main one may not fork (:func:`shapeservo.sweep.pool.fork_is_safe`): after any
progress bar, even a disabled one, every later sweep in the process spawned its workers instead of
forking them, which costs each worker its own imports and makes a script without an
``if __name__ == "__main__":`` guard run itself again in every worker.
"""

from __future__ import annotations

import functools
from typing import Any

__all__ = ["bar"]


@functools.cache
def _bar_class() -> Any:
    from tqdm import tqdm

    class Bar(tqdm):  # type: ignore[type-arg]
        monitor_interval = 0  # tqdm's own switch for the monitor thread

    return Bar


def bar(*args: Any, **kwargs: Any) -> Any:
    """``tqdm(*args, **kwargs)`` without the monitor thread."""
    return _bar_class()(*args, **kwargs)
