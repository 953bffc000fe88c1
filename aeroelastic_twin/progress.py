"""Progress bars for long offline work (tqdm on stderr, silent when not a terminal)."""
from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import TypeVar

T = TypeVar("T")


def progress(items: Iterable[T], desc: str, total: int | None = None, enabled: bool | None = None):
    """Wrap ``items`` in a progress bar on stderr; off when stderr is not a TTY unless enabled."""
    from tqdm import tqdm

    if enabled is None:
        enabled = sys.stderr.isatty()
    return tqdm(items, desc=desc, total=total, disable=not enabled, file=sys.stderr,
                dynamic_ncols=True, leave=False)
