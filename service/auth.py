"""API tokens: ``Authorization: Bearer <token>``; each token belongs to an owner.

Tokens come from two places: ``traceforge token create`` (a random token printed once; only its
SHA-256 is stored in the job store) and the ``TRACEFORGE_API_TOKENS`` environment variable
(``owner:token`` pairs separated by commas, for deployments that inject secrets). A plain hash is
enough because tokens are 256-bit random strings, not passwords: there is nothing to brute-force.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from traceforge.workers.jobs import JobStore

TOKEN_PREFIX = "tf_"


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def new_token() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def parse_env_tokens(raw: str | None) -> dict[str, str]:
    """``"alice:tok1,bob:tok2"`` -> ``{sha256(tok1): "alice", ...}``; raises ValueError if malformed."""
    out: dict[str, str] = {}
    for i, item in enumerate(p.strip() for p in (raw or "").split(",")):
        if not item:
            continue
        owner, sep, token = item.partition(":")
        if not sep or not owner.strip() or not token.strip():
            raise ValueError(f"TRACEFORGE_API_TOKENS item {i + 1} is not 'owner:token'")
        out[hash_token(token.strip())] = owner.strip()
    return out


def create_token(store: JobStore, owner: str) -> str:
    """Store a new token for ``owner``; returns the token (shown once, never stored)."""
    if not owner or ":" in owner or "," in owner:
        raise ValueError("token owner name must be non-empty and contain no ':' or ','")
    token = new_token()
    store.add_token(hash_token(token), owner)
    return token


class Authenticator:
    """Resolves a bearer token to its owner (environment tokens first, then the store)."""

    def __init__(self, store: JobStore, env_tokens: str | None):
        self.store = store
        self.env = parse_env_tokens(env_tokens)

    def owner(self, token: str) -> str | None:
        h = hash_token(token)
        for known, owner in self.env.items():
            if hmac.compare_digest(known, h):
                return owner
        return self.store.token_owner(h)
