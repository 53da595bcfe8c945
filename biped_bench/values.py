"""Checks on plain values that every layer makes (engine settings, env options, policy files)."""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np


def is_number(value: Any, finite: bool = False) -> bool:
    """A real number (Python or NumPy) and not a bool: ``True`` is an ``int`` in Python, and a typing
    error where a number is meant. ``finite``: NaN and infinities are not numbers either."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.integer, np.floating)):
        return False
    return not finite or math.isfinite(value)
