"""The exceptions the client raises: each keeps the gRPC status code and server message."""

from __future__ import annotations

import grpc


class DojoError(Exception):
    """A failed call to the dojo server.

    `code` is the gRPC status code (``grpc.StatusCode.NOT_FOUND``, ...), `message` the
    server's message (it names the bad field for INVALID_ARGUMENT). Subclasses exist for the
    codes dojo uses so callers can catch one kind: ``except dojo_client.NotFound``.
    """

    def __init__(self, code: grpc.StatusCode, message: str, method: str = "") -> None:
        self.code = code
        self.message = message
        self.method = method
        where = f" ({method})" if method else ""
        super().__init__(f"{code.name}: {message}{where}")

    @property
    def code_name(self) -> str:
        """The status code's name, e.g. ``"NOT_FOUND"``."""
        return self.code.name


class InvalidArgument(DojoError):
    """INVALID_ARGUMENT: a request field is wrong; the message names it and what is allowed."""


class NotFound(DojoError):
    """NOT_FOUND: no such job."""


class FailedPrecondition(DojoError):
    """FAILED_PRECONDITION: the job's state forbids the request (e.g. stopping an ended job)."""


class AlreadyExists(DojoError):
    """ALREADY_EXISTS: a StartJob `request_id` already created a job with a different spec."""


class ResourceExhausted(DojoError):
    """RESOURCE_EXHAUSTED: over a server limit (job memory, message size)."""


class Unauthenticated(DojoError):
    """UNAUTHENTICATED: the server wants a bearer token, or a different one."""


class Unavailable(DojoError):
    """UNAVAILABLE: the server cannot be reached (down, wrong address, TLS mismatch)."""


_BY_CODE: dict[grpc.StatusCode, type[DojoError]] = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.FAILED_PRECONDITION: FailedPrecondition,
    grpc.StatusCode.ALREADY_EXISTS: AlreadyExists,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
}


def from_rpc_error(error: grpc.RpcError, method: str = "") -> DojoError:
    """The DojoError (of the subclass for its code) for a grpc.RpcError."""
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    message = error.details() if hasattr(error, "details") else str(error)
    code = code or grpc.StatusCode.UNKNOWN
    return _BY_CODE.get(code, DojoError)(code, message or "", method)
