"""Keys given on the command line or in a file: one parser for every key.

A key is written as hexadecimal digits or as `@FILE`; a key file holds the
raw key bytes or its hex text (one line). Used for the swarm key (HMAC of
every mesh message, at least 16 bytes) and the MAVLink 2 signing key
(exactly 32 bytes). Errors say what was wrong, never the key.
"""

from __future__ import annotations

from pathlib import Path


def key_from_bytes(raw: bytes) -> bytes:
    """A key file's content: its hex text if it is hex, else the bytes themselves."""
    try:
        return bytes.fromhex(raw.strip().decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        return raw


def read_key(spec: str, what: str, *, size: int | None = None, min_size: int = 1) -> bytes:
    """The key `spec` names (hex digits or @FILE); `what` names it in errors.

    Raises ValueError (OSError for an unreadable file)."""
    if spec.startswith("@"):
        key = key_from_bytes(Path(spec[1:]).read_bytes())
    else:
        try:
            key = bytes.fromhex(spec.strip())
        except ValueError:
            raise ValueError(f"{what}: expected hexadecimal digits or @FILE") from None
    if size is not None and len(key) != size:
        raise ValueError(f"{what}: must be {size} bytes ({2 * size} hex digits), got {len(key)}")
    if len(key) < min_size:
        raise ValueError(f"{what}: must be at least {min_size} bytes, got {len(key)}")
    return key
