"""MAVLink 2 signing keys, read from a file.

Key file formats (decided by content, in this order):

1. exactly 32 bytes => the raw secret key;
2. 64 hexadecimal digits (surrounding whitespace ignored) => the key in hex;
3. anything else => a passphrase: the key is SHA-256 of the file's text with surrounding
   whitespace stripped, encoded UTF-8 (MAVProxy's ``signing setup PASSPHRASE`` convention,
   so a key set up with MAVProxy matches).

An empty file is an error. The same function serves the SITL, so both ends agree.
:func:`enable_signing` sets a pymavlink codec pair up with a key: sign everything sent,
refuse every received packet without a valid signature.
"""

from __future__ import annotations

import hashlib
import string
from pathlib import Path
from typing import Any

__all__ = ["SigningKeyError", "enable_signing", "load_signing_key", "signing_timestamp"]

_KEY_LEN = 32
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, MAVLink 2 signing epoch


class SigningKeyError(ValueError):
    """The key file is missing, unreadable or empty."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte MAVLink 2 signing key from ``path`` (see the module docstring)."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"{path}: cannot read signing key: {exc}") from None
    if len(raw) == _KEY_LEN:
        return raw
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(
            f"{path}: signing key must be 32 raw bytes, 64 hex digits or a UTF-8 passphrase"
        ) from None
    if not text:
        raise SigningKeyError(f"{path}: signing key file is empty")
    if len(text) == 2 * _KEY_LEN and all(ch in string.hexdigits for ch in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp (10 microsecond units since 2015-01-01) of a Unix time."""
    return max(int((unix_s - _SIGNING_EPOCH_UNIX_S) * 100_000), 0)


def enable_signing(tx: Any, rx: Any, key: bytes, wall_s: float) -> None:
    """Sign all that codec ``tx`` packs and refuse all that ``rx`` parses unsigned (pymavlink
    ``MAVLink`` objects; ``wall_s`` the Unix time that seeds the signing timestamp)."""
    if len(key) != _KEY_LEN:
        raise ValueError("MAVLink 2 signing key must be 32 bytes")
    tx.signing.secret_key = key
    tx.signing.sign_outgoing = True
    tx.signing.timestamp = signing_timestamp(wall_s)
    rx.signing.secret_key = key
    rx.signing.timestamp = signing_timestamp(wall_s)
    rx.signing.allow_unsigned_callback = None  # refuse every unsigned packet
