"""API keys: ``Authorization: Bearer <key>`` on every endpoint but /v1/health, when keys are
configured. A job belongs to the key that created it, by the key's digest (the store never
holds a key)."""

from __future__ import annotations

import hashlib
import hmac

from fastapi import HTTPException, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

__all__ = ["owner"]

_bearer = HTTPBearer(auto_error=False, description="an API key (when the service has keys)")


def owner(
    request: Request, credentials: HTTPAuthorizationCredentials | None = Security(_bearer)
) -> str | None:
    """The caller's owner id (the digest of its key), or None when the service is open."""
    keys: frozenset[str] = request.app.state.settings.api_keys
    if not keys:
        return None
    given = credentials.credentials if credentials is not None else ""
    # compare with every key, in constant time, so the timing tells nothing about a key
    matches = [hmac.compare_digest(given.encode(), key.encode()) for key in keys]
    if not given or not any(matches):
        raise HTTPException(
            401,
            "a valid API key is required: Authorization: Bearer <key>",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return hashlib.sha256(given.encode()).hexdigest()
