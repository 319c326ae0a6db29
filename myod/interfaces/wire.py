"""JSON on the wire (Zenoh, Foxglove, recordings): one encoder for every message myod sends.

orjson, not the standard library: a state message takes 5 us instead of 50 on the development VM. It
writes UTF-8 bytes, numpy arrays and scalars as they are (``OPT_SERIALIZE_NUMPY``), and NaN or infinity
as ``null``: strict JSON, which every reader takes (the standard library writes ``NaN``, which strict
readers such as JavaScript's ``JSON.parse`` refuse).
"""

from __future__ import annotations

import orjson

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def dumps(message: object) -> bytes:
    return orjson.dumps(message, option=_OPTIONS)
