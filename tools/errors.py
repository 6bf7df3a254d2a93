"""Typed errors of the tools. Each says what was wrong and what to try; the server turns them into tool errors
(MCP ``isError``) or HTTP 4xx, never a crash."""

from __future__ import annotations


class ToolError(Exception):
    """Base class. ``code`` is a stable machine-readable tag; ``hint`` says what to try next."""

    code = "tool_error"

    def __init__(self, message: str, hint: str | None = None) -> None:
        self.message = message
        self.hint = hint
        super().__init__(message if not hint else f"{message} — try: {hint}")

    def to_dict(self) -> dict:
        return {"code": self.code, "message": self.message, "hint": self.hint}


class TargetNotFound(ToolError):
    """Nothing above threshold answers the phrase (the paper: 'prompt the user to retry')."""

    code = "target_not_found"


class UnknownTarget(TargetNotFound):
    """The phrase matches nothing the offline detector knows."""

    code = "unknown_target"


class UnknownId(ToolError):
    """A plan_id / grounding_id that this context never issued (or that has expired)."""

    code = "unknown_id"


class InvalidRequest(ToolError):
    code = "invalid_request"


class DependencyUnavailable(ToolError):
    """A planner, detector or drone link is not available (not installed, no weights, not connected)."""

    code = "dependency_unavailable"


class Busy(ToolError):
    """Another mission is executing on this drone."""

    code = "busy"
