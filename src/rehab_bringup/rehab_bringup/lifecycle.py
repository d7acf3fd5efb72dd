"""The session's lifecycle manager: it drives the graph's managed nodes through their transitions
with the ``lifecycle_msgs`` services, as a lifecycle manager does (nav2's, ros2_control's
controller manager): configure every node, activate them in a safe order, deactivate in reverse.

The safe order: the plant (the robot's driver) is activated last, once everything that commands it
or reads it is active, and is the first to hold when the graph is taken down; the controller
follows it there, its last command a protective stop. A node that refuses a transition is named
with its reason, which it puts on ``/diagnostics`` (``lifecycle_msgs/srv/ChangeState`` answers only
true or false).
"""
from __future__ import annotations

import time

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState

from aan_core import params as P
from rehab_runtime.diagnostics import REFUSED

from .errors import NoAnswer, SessionError
from .states import refused

#: the order in which the nodes are configured and activated (deactivated in reverse)
ACTIVATE_ORDER = (P.OBSERVER, P.PATIENT, P.CONTROLLER, P.ROBOT_SIM)
#: s a node's refusal may take to reach /diagnostics after its answer
REASON_WAIT_S = 2.0
#: s a transition's answer is awaited before the node's state is asked (an answer can be lost)
ATTEMPT_S = 3.0
#: the state each transition leads to
GOAL = {"configure": "inactive", "activate": "active", "deactivate": "inactive", "cleanup": "unconfigured",
        "shutdown": "finalized"}


class LifecycleManager:
    """Drive the nodes ``names`` (graph node names, in ``namespace``) from ``node`` (the session's
    supervisor, whose ``diagnostics`` hold each node's last status); ``spin()`` turns its executor
    once and ``check()`` raises if a process of the graph is lost. ``log``: every transition asked,
    in order, as ``{"node", "transition", "ok", "s"}``."""

    def __init__(self, node, spin, check, names=ACTIVATE_ORDER, namespace: str = "/"):
        self.node, self.spin, self.check = node, spin, check
        self.names = [n for n in ACTIVATE_ORDER if n in names]
        self.fqn = {n: namespace.rstrip("/") + "/" + n for n in self.names}
        self.change = {n: node.create_client(ChangeState, f"{self.fqn[n]}/change_state") for n in self.names}
        self.get = {n: node.create_client(GetState, f"{self.fqn[n]}/get_state") for n in self.names}
        self.log: list[dict] = []
        self.active: list[str] = []

    def _until(self, done, deadline: float, what: str, quiet: bool = False) -> None:
        """Spin until ``done()``; past ``deadline``: SessionError ``what`` (``quiet``: return)."""
        while not done():
            if time.monotonic() > deadline:
                if quiet:
                    return
                raise NoAnswer(f"{what} (lifecycle)")
            self.spin()
            if self.check is not None:
                self.check()

    def wait_for_services(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        missing = lambda: [self.fqn[n] for n in self.names  # noqa: E731
                           if not (self.change[n].service_is_ready() and self.get[n].service_is_ready())]
        self._until(lambda: not missing(), deadline,
                    f"no lifecycle services from {', '.join(missing() or ['?'])} within {timeout:g} s")

    def transition(self, name: str, label: str, timeout: float) -> bool:
        """Ask node ``name`` for transition ``label`` (configure, activate, deactivate, cleanup,
        shutdown); whether it succeeded.

        An answer can be lost (Fast DDS drops a service response when the client's response reader
        is not matched yet at the server; seen here with two sessions starting at once): after
        :data:`ATTEMPT_S` without one, the node's state says whether it was carried out; the request
        goes again only once the state is known and still the one it was asked from (a node answers
        a transition it does not offer with false: ``GraphNode``), and a refusal after a repeat is
        checked the same way (the first may have been carried out after all). All of it within
        ``timeout`` s."""
        ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP}
        req = ChangeState.Request()
        if label in ids:
            req.transition.id = ids[label]
        else:
            req.transition.label = label            # e.g. shutdown: its id depends on the state
        t0 = time.monotonic()
        deadline, attempts, ok = t0 + timeout, 0, None
        fut = state = None
        left = lambda: max(0.0, deadline - time.monotonic())            # noqa: E731
        while ok is None:
            if fut is None or state is not None:      # never asked, or known not to be carried out: ask
                attempts += 1
                fut = self.change[name].call_async(req)
            self._until(fut.done, time.monotonic() + min(ATTEMPT_S, left()), "", quiet=True)
            if fut.done() and (fut.result().success or attempts == 1):
                ok = bool(fut.result().success)
                break
            # no answer yet, or a repeat refused: the node's state says what happened
            state = self.state(name, min(ATTEMPT_S, left()), quiet=True)
            if state == GOAL[label]:
                ok = True
            elif fut.done() and state is not None:
                ok = bool(fut.result().success)
            elif time.monotonic() >= deadline:
                raise SessionError(f"{self.fqn[name]} did not answer {label} within {timeout:g} s "
                                   f"({attempts} request(s); its state: {state or 'no answer'}) (lifecycle)")
        self.log.append({"node": self.fqn[name], "transition": label, "ok": ok, "s": round(time.monotonic() - t0, 4)}
                        | ({"requests": attempts} if attempts > 1 else {}))
        return ok

    def state(self, name: str, timeout: float = 5.0, quiet: bool = False) -> str | None:
        """The current lifecycle state's label of node ``name`` (``~/get_state``); ``quiet``: None
        if no answer came within ``timeout`` s (else SessionError)."""
        fut = self.get[name].call_async(GetState.Request())
        self._until(fut.done, time.monotonic() + timeout, f"{self.fqn[name]} did not answer get_state", quiet=quiet)
        return fut.result().current_state.label if fut.done() else None

    def reason(self, name: str, label: str) -> str:
        """What node ``name`` said of its refusal of ``label`` (its last /diagnostics)."""
        deadline = time.monotonic() + REASON_WAIT_S
        while time.monotonic() < deadline:
            said = self.node.diagnostics.get(self.fqn[name], {})
            if refused(said, label):
                return said.get("message", "")
            self.spin()
        return f"{self.fqn[name]}: {REFUSED} {label} (no reason on /diagnostics; see its log)"

    def bring_up(self, timeout: float) -> None:
        """Configure every node, then activate them in :data:`ACTIVATE_ORDER`; SessionError naming a
        node that refuses, with its reason."""
        self.wait_for_services(timeout)
        for label in ("configure", "activate"):
            for n in self.names:
                if not self.transition(n, label, timeout):
                    raise SessionError(self.reason(n, label))
                if label == "activate":
                    self.active.append(n)

    def take_down(self, timeout: float = 2.0) -> list[str]:
        """Deactivate the active nodes in reverse order (the plant first: it holds the robot; then
        the controller, its last command the protective stop), each within ``timeout`` s; returns
        what could not be done (a lost node), in words. Bounded: for a session that is stopping."""
        left = []
        self.check = None                 # a lost process is what this is for: no error on it here
        for n in reversed(self.active):
            try:
                if not self.transition(n, "deactivate", timeout):
                    left.append(f"{self.fqn[n]} refused to deactivate")
            except SessionError as e:
                left.append(str(e))
        self.active = []
        return left
