"""The client's exceptions: one base, `BFMError`, a subclass per way a call can fail, each raised `from` its cause."""

from __future__ import annotations

from typing import Any


class BFMError(Exception):
    """Anything the client raises on purpose."""


class TransportError(BFMError):
    """The request did not get an answer (the network, not the server, failed)."""


class ConnectionFailed(TransportError):
    """The server could not be reached, or dropped the connection (retried first where that is safe)."""


class Timeout(TransportError):
    """The server took longer than the client's timeout."""


class ServerError(BFMError):
    """The server answered with an error: `status` (4xx: the request; 5xx: the server) and its message.

    `errors` holds the field-by-field validation errors of a 422 when the server sent them;
    `retry_after` the seconds a 503 asked to wait.
    """

    def __init__(
        self, status: int, message: str, errors: list[dict[str, Any]] | None = None, retry_after: float | None = None
    ) -> None:
        super().__init__(f"{status}: {message}")
        self.status = status
        self.message = message
        self.errors = errors
        self.retry_after = retry_after


class ProtocolError(BFMError):
    """The server's answer could not be understood (not the format this client speaks)."""
