"""The one safety component of the nodes that command the robot (the plant and the real-time
controller): their protective stop (:class:`aan_core.safety.ProtectiveStop`, the pose held against
gravity and the patient's push), latched with a reason, said once (the log's error line and
``safety_event`` ``protective_stop``), engaged by the e-stop, released by ``safety_reset`` unless the
node's own state forbids it. What differs between the two is asked of the node: the state it holds at
(:meth:`RobotSafety.held_state`), what else a stop ends (:meth:`RobotSafety.stop_engaged`: the
controller's running trial) and why a reset is refused (:meth:`RobotSafety.reset_refused`)."""
from __future__ import annotations

from aan_core.safety import ProtectiveStop, StopGains, for_sampled_loop


class RobotSafety:
    """Mixin of a :class:`rehab_runtime.base.GraphNode` that commands the robot. ``self.stop`` is made
    by :meth:`make_stop` in the node's ``configure``."""

    stop: ProtectiveStop

    def make_stop(self, link, torque_limit, dt: float) -> None:
        """The node's latch: ``link`` the robot's link constants, ``torque_limit`` (N·m per joint) the
        hold's bound (the plant's actuators, the controller's command limit), ``dt`` (s) the step the
        hold is computed at; gains from ``protective_stop.*``, lowered (and said, once) where that step
        cannot carry them."""
        gains, note = for_sampled_loop(link, StopGains.from_values(self.values, torque_limit), dt)
        if note:
            self.get_logger().warning(note)
        self.stop = ProtectiveStop(link, gains)

    def held_state(self) -> tuple:
        """``(q, dq, tau, now_ns)``: the state the stop latches at (rad, rad/s), the torque applied now
        (N·m; None: hold ``q`` itself, not bumpless) and the node's time of it (ns)."""
        raise NotImplementedError

    def stop_engaged(self, reason: str, abort: bool) -> None:
        """What else the stop just latched ends (``abort``: the caller's say whether it ends a trial)."""

    def reset_refused(self) -> str | None:
        """Why ``safety_reset`` may not release the stop now (None: it may)."""
        return None

    def engage_stop(self, reason: str, abort: bool = True) -> bool:
        """Latch the protective stop at :meth:`held_state` (bumpless from the torque applied), and say so
        once; returns whether it was not engaged before (the first reason is the one kept)."""
        q, dq, tau, now_ns = self.held_state()
        if not self.stop.engage(reason, q, now_ns, dq, tau):
            return False
        self.get_logger().error(f"protective stop: {reason}")
        self.safety_event("protective_stop", reason=reason, pose=self.stop.pose, q=q, dq=dq)
        self.stop_engaged(reason, abort)
        return True

    def on_e_stop(self) -> None:
        self.engage_stop("e-stop")

    def on_safety_reset(self) -> bool:
        """``safety_reset``: the stop released (``safety_event`` ``reset`` naming what it held for),
        unless :meth:`reset_refused` says why not; whether one was released."""
        if why := self.reset_refused():
            self.get_logger().error(f"safety_reset refused: {why}")
            return False
        reason = self.stop.reset()
        if reason is not None:
            self.safety_event("reset", reason=reason)
        return reason is not None
