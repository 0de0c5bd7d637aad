"""Files written whole or not at all: a reader (the runner, a monitor) never sees half of one.

:func:`write_json_atomic` writes to a temporary file in the target's folder, then renames it
over the target (atomic on POSIX); numpy scalars and arrays are written as numbers and lists.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_json_atomic"]


def write_json_atomic(
    path: Path, doc: dict[str, Any], *, indent: int | None = None, allow_nan: bool = True
) -> None:
    """Write ``doc`` as JSON to ``path`` via a temporary file in the same folder, then rename.

    ``allow_nan=False`` refuses NaN and infinities (a report to share must be strict JSON).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f, indent=indent, allow_nan=allow_nan, default=_json_default)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)
