"""The one error a session ends with; its text names the cause (and the kept logs)."""
from __future__ import annotations


class SessionError(RuntimeError):
    pass
