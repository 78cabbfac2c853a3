"""Where and how a recording writes: :class:`RecordingConfig`, validated once (docs/RECORDING.md).

Split from :mod:`sutton_rl.mcap.recording`, which re-exports these names.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from sutton_rl.core.config import ConfigError
from sutton_rl.mcap.writer import COMPRESSIONS

#: What a recording may do at its budget (``on_budget``; the policies are :data:`sutton_rl.mcap.
#: recording.BUDGET_POLICIES`).
BUDGET_POLICY_NAMES = ("stop", "rotate")

#: The smallest disk budget accepted: header, metadata, schemas and summary need a few KiB.
MIN_BUDGET_BYTES = 64 * 1024
#: The smallest rotation part.
MIN_PART_BYTES = 16 * 1024
#: Free space a recording needs to start, unless told otherwise.
DEFAULT_MIN_FREE_BYTES = 1 << 20


def sanitize_label(label: str) -> str:
    """``label`` made safe as a file-name part (``a/b=1`` -> ``a_b_1``)."""
    out = re.sub(r"[^A-Za-z0-9._-]+", "_", str(label)).strip("._-")
    return out or "recording"


@dataclass(frozen=True)
class RecordingConfig:
    """Where and how a :class:`~sutton_rl.mcap.recording.Recording` writes.

    ``budget_bytes`` caps the bytes on disk of the session (None: no cap).  When a write
    would pass it, ``on_budget`` says what happens: ``stop`` drops every later message
    (one warning), ``rotate`` closes the file, goes on in ``<name>.<part>.mcap`` and
    deletes the session's oldest parts so the total stays within the budget; a part holds
    at most ``part_bytes`` (default a quarter of the budget).
    """

    directory: str
    label: str = "recording"
    budget_bytes: int | None = None
    on_budget: str = "stop"
    compression: str = "zstd"
    part_bytes: int | None = None
    min_free_bytes: int = DEFAULT_MIN_FREE_BYTES

    def __post_init__(self) -> None:
        object.__setattr__(self, "directory", os.fspath(self.directory))
        if not self.directory:
            raise ConfigError("recording.directory = '' is invalid: a directory path")
        if not isinstance(self.label, str):
            raise ConfigError(f"recording.label = {self.label!r} is invalid: a string")
        if self.budget_bytes is not None and (not _is_int(self.budget_bytes) or self.budget_bytes < MIN_BUDGET_BYTES):
            raise ConfigError(f"recording.budget_bytes = {self.budget_bytes!r} is invalid: "
                              f"null (no limit) or an integer >= {MIN_BUDGET_BYTES}")
        if self.on_budget not in BUDGET_POLICY_NAMES:
            raise ConfigError(f"recording.on_budget = {self.on_budget!r} is invalid: "
                              f"one of {sorted(BUDGET_POLICY_NAMES)}")
        if self.compression not in COMPRESSIONS:
            raise ConfigError(f"recording.compression = {self.compression!r} is invalid: one of {sorted(COMPRESSIONS)}")
        if self.part_bytes is not None:
            top = self.budget_bytes if self.budget_bytes is not None else None
            bad = not _is_int(self.part_bytes) or self.part_bytes < MIN_PART_BYTES  # checked first: an int
            if bad or (top is not None and self.part_bytes > top):
                raise ConfigError(f"recording.part_bytes = {self.part_bytes!r} is invalid: null or an integer in "
                                  f"[{MIN_PART_BYTES}, budget_bytes]")
        if not _is_int(self.min_free_bytes) or self.min_free_bytes < 0:
            raise ConfigError(f"recording.min_free_bytes = {self.min_free_bytes!r} is invalid: an integer >= 0")

    @property
    def file_limit(self) -> int | None:
        """Bytes one file may hold (None: unlimited)."""
        if self.budget_bytes is None:
            return None
        if self.on_budget == "rotate":
            return self.part_bytes if self.part_bytes is not None else max(MIN_PART_BYTES, self.budget_bytes // 4)
        return self.budget_bytes


def _is_int(x: object) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)
