# SPDX-License-Identifier: MIT
"""Content digests of sweep cases: what a finished case file was computed from.

A sweep's case file records :func:`case_digest`: the
case, every setting, the cycle's samples and the bytes of the vehicle file and
of every map file it names. A case whose file holds the same digest is reused;
one whose inputs changed (a path names a file, not its content) is recomputed.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from hevopt import cycles
from hevopt.jsonio import to_jsonable as _jsonable

if TYPE_CHECKING:
    from hevopt.comparisons.sweep._cases import SweepCase, SweepConfig


def _file_bytes_digest(paths: Iterable[Path]) -> str:
    digest = hashlib.sha256()
    for path in paths:
        digest.update(str(path.name).encode() + b"\0")
        try:
            digest.update(path.read_bytes())
        except OSError as error:
            digest.update(f"<unreadable: {error.__class__.__name__}>".encode())
        digest.update(b"\0")
    return digest.hexdigest()


def vehicle_digest(vehicle: str | None) -> str:
    """Digest of a vehicle file and every map file it names (``"built-in"`` for none)."""
    if not vehicle:
        return "built-in"
    from hevopt.model.vehicle_io import map_files

    return _file_bytes_digest(map_files(vehicle))


def cycle_digest(cycle: str, config: SweepConfig) -> str:
    """Digest of the samples of a case's cycle (after ``duration_s``): its content."""
    loaded = cycles.load(cycle)
    if config.duration_s is not None:
        loaded = loaded.head(config.duration_s)
    digest = hashlib.sha256(loaded.name.encode())
    digest.update(loaded.time_s.astype(float).tobytes())
    digest.update(loaded.speed_mps.astype(float).tobytes())
    return digest.hexdigest()


def case_digest(
    case: SweepCase, config: SweepConfig, *, vehicle: str | None = None, cycle: str | None = None
) -> str:
    """Content digest of one case: the case, every setting, the cycle and vehicle contents.

    ``vehicle``/``cycle`` pass precomputed :func:`vehicle_digest`/:func:`cycle_digest`.
    """
    data = {
        "case": asdict(case),
        "config": config.to_dict(),
        "vehicle": vehicle if vehicle is not None else vehicle_digest(config.vehicle),
        "cycle": cycle if cycle is not None else cycle_digest(case.cycle, config),
    }
    text = json.dumps(_jsonable(data), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()
