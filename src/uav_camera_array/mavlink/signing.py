"""MAVLink 2 message signing: the key, the link id and the timestamps.

The key is 32 bytes. A key file holds either 64 hexadecimal characters (the
key itself) or a passphrase, which becomes the key as MAVProxy's
``signing setup PASSPHRASE`` makes it: ``SHA-256(passphrase.encode("ascii"))``
(MAVProxy/modules/mavproxy_signing.py, ``passphrase_to_key``), so an autopilot
set up from MAVProxy with that passphrase accepts us.

Timestamps follow the MAVLink 2 signing spec: 48-bit count of 10 microsecond
units since 2015-01-01 00:00:00 UTC, strictly increasing per (system,
component, link id) stream. pymavlink only adds one per message after its
initial value, so at 200 messages/s our timestamp would fall behind the wall
clock by almost a second every second; a receiver that restarts accepts a new
stream only within one minute of its own clock. :func:`refresh_timestamp`
keeps the outgoing timestamp at or above the wall clock before each send.

The key never appears in a log, repr or error message: :class:`SigningKey`
shows only a short SHA-256 fingerprint of it (not reversible).
"""

from __future__ import annotations

import hashlib
import string
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import UserError

# 2015-01-01T00:00:00Z as a Unix time: the signing epoch.
SIGNING_EPOCH = 1420070400
# MAVLink says RADIO_STATUS (109) and RADIO (166) may come unsigned: radios cannot sign.
UNSIGNED_ALWAYS_ALLOWED = frozenset({109, 166})


class SigningError(UserError, ValueError):
    """The signing key file is unreadable, empty or unusable; names the file, never the key."""


class SigningKey:
    """A 32-byte MAVLink 2 secret key that hides itself from logs.

    ``fingerprint`` (first 8 hex digits of SHA-256 of the key) tells two keys apart
    in a report without revealing either.
    """

    __slots__ = ("_key", "source")

    def __init__(self, key: bytes, source: str = "key") -> None:
        if len(key) != 32:
            raise SigningError(f"{source}: a MAVLink 2 signing key is 32 bytes, got {len(key)}")
        self._key = bytes(key)
        self.source = source

    @property
    def secret(self) -> bytes:
        """The 32 raw bytes, for pymavlink only."""
        return self._key

    @property
    def fingerprint(self) -> str:
        return hashlib.sha256(self._key).hexdigest()[:8]

    def __repr__(self) -> str:
        return f"SigningKey(source={self.source!r}, fingerprint={self.fingerprint})"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SigningKey) and other._key == self._key

    def __hash__(self) -> int:
        return hash(self._key)


def passphrase_to_key(passphrase: str) -> SigningKey:
    """The key MAVProxy's ``signing setup PASSPHRASE`` makes: SHA-256 of the ASCII passphrase.

    Raises :class:`SigningError` for an empty or non-ASCII passphrase (MAVProxy
    would fail on it too).
    """
    if not passphrase:
        raise SigningError("signing passphrase is empty")
    try:
        data = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise SigningError(
            "signing passphrase must be ASCII (as MAVProxy's signing setup requires)"
        ) from None
    return SigningKey(hashlib.sha256(data).digest(), source="passphrase")


def parse_key(text: str, source: str = "key") -> SigningKey:
    """A key from text: 64 hex digits are the key, anything else is a passphrase.

    Surrounding whitespace (a trailing newline) is ignored. Raises
    :class:`SigningError` naming ``source`` when the text is empty.
    """
    text = text.strip()
    if not text:
        raise SigningError(f"{source}: empty; expected 64 hex digits or a passphrase")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return SigningKey(bytes.fromhex(text), source=source)
    if not text.isascii():
        raise SigningError(
            f"{source}: a passphrase must be ASCII (as MAVProxy's signing setup requires)"
        )
    return SigningKey(hashlib.sha256(text.encode("ascii")).digest(), source=source)


def load_key(path: str | Path) -> SigningKey:
    """Read a key file (64 hex digits, or a passphrase on its first line).

    Raises :class:`SigningError` naming the file when it cannot be read or is empty.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise SigningError(f"{path}: cannot read the signing key file: {reason}") from None
    lines = [line for line in text.splitlines() if line.strip()]
    return parse_key(lines[0] if lines else "", source=str(path))


def signing_timestamp(unix_time: float) -> int:
    """Unix time (s) -> MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC)."""
    return int((max(unix_time, SIGNING_EPOCH) - SIGNING_EPOCH) * 100_000)


def refresh_timestamp(mav: Any, unix_time: float) -> None:
    """Raise pymavlink's outgoing signing timestamp to the wall clock if it lags.

    Never lowers it: per the spec timestamps must only increase within a stream.
    """
    signing = mav.signing
    now = signing_timestamp(unix_time)
    if signing.timestamp < now:
        signing.timestamp = now


def make_unsigned_filter(refuse_unsigned: bool, counter: Callable[[int], None] | None = None):
    """The ``allow_unsigned_callback`` pymavlink calls for each unsigned incoming message.

    With ``refuse_unsigned`` only RADIO_STATUS/RADIO pass (radios cannot sign);
    everything else is dropped and ``counter(msg_id)`` is told.
    """

    def allow(_mav: Any, msg_id: int) -> bool:
        if not refuse_unsigned or msg_id in UNSIGNED_ALWAYS_ALLOWED:
            return True
        if counter is not None:
            counter(msg_id)
        return False

    return allow
