"""Where a learner's wall time goes: simulator, expert, inference, update."""

from __future__ import annotations

import contextlib
import time
from collections import defaultdict
from collections.abc import Iterator


class Split:
    """Accumulated wall seconds per part of a training loop (``with split("simulator"):``)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextlib.contextmanager
    def __call__(self, part: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[part] += time.perf_counter() - start

    def summary(self) -> dict[str, float]:
        """Seconds per part so far, rounded (the progress line's ``split_s``)."""
        return {part: round(s, 2) for part, s in self.seconds.items()}
