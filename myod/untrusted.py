"""Bytes from outside (a config file, a Zenoh payload) turned into text, with a bound on the size."""

from __future__ import annotations


class UntrustedInput(ValueError):
    """Bytes that cannot be taken as text; the message says why."""


def bounded_text(raw: bytes, max_bytes: int) -> str:
    """``raw`` as UTF-8 text, or UntrustedInput: larger than ``max_bytes``, or not UTF-8."""
    if len(raw) > max_bytes:
        raise UntrustedInput(f"{len(raw)} bytes is too large (at most {max_bytes})")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UntrustedInput(f"not UTF-8 text (invalid byte at offset {exc.start})") from None
