"""numpy's clip ufunc and count_nonzero without their Python wrappers.

The same numbers as np.clip / np.count_nonzero; on a few dozen robots the wrapper costs more
than the work. Private numpy names, so they are looked up where each numpy version keeps
them, with the public functions as the fallback.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np


def _load() -> tuple[Any, Any]:
    for base in ("numpy._core", "numpy.core"):
        try:
            umath = importlib.import_module(f"{base}.umath")
            multiarray = importlib.import_module(f"{base}.multiarray")
            return umath.clip, multiarray.count_nonzero
        except (ImportError, AttributeError):
            continue
    return np.clip, np.count_nonzero


clip, count_nonzero = _load()
