"""JSON as every file the toolkit writes holds it: strict JSON, which `jq`, `JSON.parse` and any other parser read.

Python's json writes NaN and Infinity as bare tokens that no other parser takes; a figure with nothing to measure
(D1 on no kept pixel, TEPE of a one-frame run, a latency with no frame) is written `null` instead. numpy scalars
and arrays become plain numbers and lists."""

from __future__ import annotations

import json
import math

import numpy as np


def finite(value):
    """`value` with every non-finite float as None and numpy values as plain Python ones (dicts, lists, tuples walked)."""
    if isinstance(value, dict):
        return {key: finite(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(item) for item in value]
    if isinstance(value, np.ndarray):
        return finite(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def json_text(value, default=None, **options) -> str:
    """json.dumps of `finite(value)`, refusing anything that would still not be strict JSON. `default` converts what
    json does not know (applied before the walk, so its results are made finite too)."""
    def convert(item):
        if default is None:
            raise TypeError(f"{type(item).__name__} is not JSON serialisable")
        return finite(default(item))

    return json.dumps(finite(value), allow_nan=False, default=convert, **options)
