"""Passwords (Argon2id through pwdlib) and opaque bearer tokens (stored only as SHA-256)."""

from __future__ import annotations

import hashlib
import secrets
import string
from dataclasses import dataclass

from pwdlib import PasswordHash
from pwdlib.hashers.argon2 import Argon2Hasher

from app.server.settings import ServerSettings

TOKEN_BYTES = 32
ONE_TIME_PASSWORD_LENGTH = 20
PASSWORD_ALPHABET = string.ascii_letters + string.digits


@dataclass(frozen=True)
class Passwords:
    """Hashing with the configured Argon2id cost; ``dummy_hash`` equalises unknown-user timing."""

    hasher: PasswordHash
    dummy_hash: str

    def hash(self, password: str) -> str:
        return self.hasher.hash(password)

    def verify(self, password: str, password_hash: str | None) -> bool:
        """Always runs one Argon2 verification, also for an unknown user (``password_hash`` None)."""
        matched = self.hasher.verify(password, password_hash or self.dummy_hash)
        return matched and password_hash is not None


def make_passwords(settings: ServerSettings) -> Passwords:
    hasher = PasswordHash((Argon2Hasher(
        time_cost=settings.argon2_time_cost, memory_cost=settings.argon2_memory_kib,
        parallelism=settings.argon2_parallelism,
    ),))
    return Passwords(hasher, hasher.hash(secrets.token_urlsafe(16)))


def new_token() -> str:
    return secrets.token_urlsafe(TOKEN_BYTES)


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def one_time_password() -> str:
    return "".join(secrets.choice(PASSWORD_ALPHABET) for _ in range(ONE_TIME_PASSWORD_LENGTH))
