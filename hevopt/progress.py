# SPDX-License-Identifier: MIT
"""A small progress bar on stderr that can be turned off.

Kept in-house (a dozen lines) rather than adding tqdm as a dependency. It is
silent when ``enabled`` is False, when stderr is not a terminal and
``force`` is False, or when the environment sets ``HEVOPT_PROGRESS=0``.
"""

from __future__ import annotations

import os
import sys
import time


class Progress:
    """Context manager: ``with Progress(total, "DP backward") as bar: bar.update()``."""

    def __init__(self, total: int, label: str, enabled: bool = True, force: bool = False):
        self.total = max(int(total), 1)
        self.label = label
        self.count = 0
        self._start = time.perf_counter()
        self._last = 0.0
        env_off = os.environ.get("HEVOPT_PROGRESS", "1") == "0"
        self.enabled = enabled and not env_off and (force or sys.stderr.isatty())

    def __enter__(self) -> Progress:
        return self

    def update(self, n: int = 1) -> None:
        self.count += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and self.count < self.total:
            return
        self._last = now
        fraction = min(self.count / self.total, 1.0)
        filled = int(30 * fraction)
        elapsed = now - self._start
        sys.stderr.write(
            f"\r{self.label}: [{'#' * filled}{'.' * (30 - filled)}] "
            f"{self.count}/{self.total} {elapsed:5.1f} s"
        )
        sys.stderr.flush()

    def __exit__(self, *exc) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
