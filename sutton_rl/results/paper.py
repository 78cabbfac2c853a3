"""The paper's numbers, shipped as package data (``paper.json``): what a report compares with.

Sutton (1996) prints no table: the numbers are the ranges its figures' axes span (docs/PAPER.md,
docs/REPLICATION.md; ``test/unit/test_report.py`` holds both documents to this file).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any

FORMAT = "sutton_rl-paper/1"


@dataclass(frozen=True)
class PaperRange:
    """Figure 7 of one task in the paper: the range of its measure at the best α over λ."""

    task: str
    measure: str
    unit: str
    low: float
    high: float
    first_n: int | None = None
    runs: int | None = None


@lru_cache(maxsize=1)
def paper_data() -> Mapping[str, Any]:
    """The parsed ``paper.json`` (``ValueError`` if it is not the format this code reads)."""
    doc = json.loads(resources.files("sutton_rl.results").joinpath("paper.json").read_text(encoding="utf-8"))
    if doc.get("format") != FORMAT:
        raise ValueError(f"sutton_rl/results/paper.json: format {doc.get('format')!r}, expected {FORMAT!r}")
    return doc


def figure7() -> dict[str, PaperRange]:
    """Figure 7's range per task."""
    return {task: PaperRange(task, v["measure"], v["unit"], float(v["low"]), float(v["high"]), v.get("first_n"),
                             v.get("runs"))
            for task, v in paper_data()["figure7"].items()}
