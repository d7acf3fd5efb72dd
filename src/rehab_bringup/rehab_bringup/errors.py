"""The one error a session ends with; its text names the cause (and the kept logs)."""
from __future__ import annotations


class SessionError(RuntimeError):
    pass


class NoAnswer(SessionError):
    """A node of the graph did not answer the lifecycle in time (its services never appeared, or a
    transition was not answered): the processes were alive, so their stacks say where they are."""


class Starved(SessionError):
    """The real-time guard demoted the graph: its SCHED_FIFO threads took every core from the runner (or
    outlived the runner's deadline). The machine broke the session's precondition; the session measured
    nothing it may report."""


class GraphFault(SessionError):
    """A process of the graph ended (or failed) before the session's end: the rest were kept in their
    safe state for a while, recorded, then stopped."""


class VerdictError(SessionError):
    """A real-time session that ran to its end but fails its verdict (missed deadlines, stale steps,
    a protective stop); ``result`` is the session's summary, with ``"verdict"``."""

    def __init__(self, text: str, result: dict):
        super().__init__(text)
        self.result = result
