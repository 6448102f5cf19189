"""API keys: read once, held only as SHA-256 hashes, compared in constant time."""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass
from pathlib import Path

from core.config import Settings

ANONYMOUS = "anonymous"


@dataclass(frozen=True)
class Caller:
    name: str
    admin: bool


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def _pairs(text: str, source: str, separator: str) -> list[tuple[str, str]]:
    pairs = []
    for number, raw in enumerate(text.split(separator), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        name, sep, key = line.partition(":")
        if not sep or not name.strip() or not key.strip():
            raise ValueError(f"{source}: entry {number} is not `name:key`")
        if len(key.strip()) < 16:
            raise ValueError(f"{source}: the key of {name.strip()!r} is shorter than 16 characters")
        pairs.append((name.strip(), key.strip()))
    return pairs


class KeyStore:
    def __init__(self, settings: Settings):
        pairs: list[tuple[str, str]] = []
        if settings.api_keys_file:
            path = Path(settings.api_keys_file)
            pairs += _pairs(path.read_text(), str(path), "\n")
        if settings.api_keys:
            pairs += _pairs(settings.api_keys, "PANOPLAN_API_KEYS", ",")
        # Only hashes are kept: a memory dump or a log line never shows a key.
        self._by_hash = {hash_key(key): name for name, key in pairs}
        self.admins = settings.admin_names
        self.anonymous = settings.allow_anonymous and not self._by_hash
        if not self._by_hash and not settings.allow_anonymous:
            raise ValueError(
                "no API keys: set PANOPLAN_API_KEYS_FILE (lines of name:key) or "
                "PANOPLAN_API_KEYS, or PANOPLAN_ALLOW_ANONYMOUS=true for loopback use"
            )

    def __len__(self) -> int:
        return len(self._by_hash)

    def lookup(self, key: str) -> Caller | None:
        digest = hash_key(key)
        for known, name in self._by_hash.items():
            if hmac.compare_digest(known, digest):
                return Caller(name=name, admin=name in self.admins)
        return None
