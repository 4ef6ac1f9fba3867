"""
Values made ready for strict JSON (``allow_nan=False``): the one sanitiser of the project.

Design results, the designer's service reply and the offline tools' reports all go through
:func:`json_ready`, so every non-finite float is written as ``null`` and no NumPy type reaches
the encoder.
"""

import math

import numpy as np


def json_ready(value):
    """
    Return ``value`` as plain JSON types, with ``None`` for every non-finite float.

    Arrays become lists, NumPy scalars Python numbers, tuples lists and dict keys strings.
    """
    if isinstance(value, dict):
        return {str(key): json_ready(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(item) for item in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    return value
