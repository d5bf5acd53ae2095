"""Order updates (VDA 5050 2.0 section 6.6): an AGV's next task appended to its running order.

A mixin of :class:`desim.fleet.master.MasterCore`, on with ``order_updates=True``
(``--order-updates on``). Without it every task is a new order: the AGV finishes its
inspection, reports itself free, and waits at the point for the master's next order (a state,
a tick and an order's round trip). With it, the decision the plant makes when a robot becomes
free is made ``lookahead_s`` simulated seconds before: when an AGV on a task order stands at
its order's last base node with its inspection RUNNING and predicted to end within
``lookahead_s`` (the task's service time times the calibrated factor of its kind), the
allocator is asked the plant's own decision for that AGV shown free where it stands, with the
battery it will have then (:meth:`desim.fleet.decide.DecisionBoard.plant`'s ``ahead``). A task
(or "charge") it chooses goes to the AGV as an order update: the same orderId, orderUpdateId
plus one, the new base starting at the running order's last base node (same nodeId and
sequenceId, no actions) and going on to the task's point (or a dock), all released. The AGV
drives on the moment its inspection ends. "Wait" holds the AGV as at any decision.

What can happen to an update:

- its state shows the new orderUpdateId: accepted (:attr:`AgvTwin.accepted`);
- not shown after ``resend_s``: sent again like an order, then given up
  (:meth:`_update_rejected`);
- an order error while it is pending (``orderUpdateError``: a stale id, a base that does not
  start at the last base node): refused; the appended task goes back to the queue and the
  order the AGV runs stays the twin's;
- the inspection ends (FINISHED or FAILED): the appended task becomes the AGV's task
  (:meth:`_promote`);
- a fault before that: the appended task goes back to the queue with the current one; if the
  AGV recovers still running the updated order, the order is cancelled;
- a preempting alarm: cancelOrder as before (an update cannot take back released base nodes),
  which ends both tasks; an AGV whose update is not yet accepted is not preempted.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from desim.fleet.common import Outgoing, path_to
from desim.fleet.messages import Action, Edge, Node, NodePosition, Order
from desim.records import TaskState
from planning import Path

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore
    from desim.fleet.twin import AgvTwin

__all__ = ["OrderUpdates"]

log = logging.getLogger("desim.fleet")


class OrderUpdates:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: order updates."""

    # ------------------------------------------------------------------ when
    def _ends_soon(self: MasterCore, agv: AgvTwin) -> bool:
        """Whether ``agv`` stands at the end of its task order's base with its inspection
        running and predicted to end within ``lookahead_s``: the AGV whose next decision the
        master may take now."""
        order = agv.order
        if (
            order is None
            or agv.order_kind != "task"
            or agv.task is None
            or agv.next_kind
            or not agv.accepted
            or agv.cancel_id
            or agv.fault
            or agv.fatal
            or agv.driving
            or agv.pending_nodes
            or agv.pending_edges
            or agv.inspect_start_t is None
            or agv.reported_update != order.orderUpdateId
            or agv.hold_until_t > self.now
            or agv.backoff_until_t > self.now
        ):
            return False
        task = self.tasks.get(agv.task)
        if task is None or task.state is not TaskState.IN_SERVICE:
            return False
        factor = self.calibrator.service_factor.get(task.kind, 1.0)
        end_t = agv.inspect_start_t + task.remaining_s * factor
        return end_t - self.now <= self.lookahead_s

    def _appends(self: MasterCore, wall: float | None) -> list[Outgoing]:
        """The decisions taken ahead for the AGVs whose inspection ends soon (waiting tasks
        only: with an empty queue the plant makes no decision either)."""
        out: list[Outgoing] = []
        for agv in self.agvs:
            if not self.queue:
                break
            if self._ends_soon(agv) and self._rate_ok(agv):
                sent = self._contained(agv, self._decide_ahead, agv, wall)
                out += sent or []
        return out

    def _decide_ahead(self: MasterCore, agv: AgvTwin, wall: float | None) -> list[Outgoing]:
        board = self.board.plant(self, ahead=agv)
        self.counts["decisions_ahead"] += 1
        return self._decide(agv, board, wall, append=True)

    # ------------------------------------------------------------------ the update
    def _update(self: MasterCore, agv: AgvTwin, goal_cell, final: Action) -> tuple[Order, Path]:
        """The update of ``agv``'s running order that takes it from the order's last base node
        to ``goal_cell``, ending in ``final``."""
        current = agv.order
        assert current is not None
        stitch = current.nodes[-1]
        assert stitch.nodePosition is not None
        path = path_to(self.station, (stitch.nodePosition.x, stitch.nodePosition.y), goal_cell)
        grid = self.station.grid
        update_id = current.orderUpdateId + 1
        prefix = f"{current.orderId}-u{update_id}"
        nodes = [stitch.model_copy(update={"actions": []})]
        edges: list[Edge] = []
        if len(path.waypoints) == 1:  # the next task is where it stands
            nodes[0] = nodes[0].model_copy(update={"actions": [final]})
        for i, (x, y) in enumerate(path.waypoints):
            if i == 0:
                continue
            r, c = grid.cell_at_xy(float(x), float(y))
            last = i == len(path.waypoints) - 1
            nodes.append(
                Node(
                    nodeId=f"c{r}-{c}",
                    sequenceId=stitch.sequenceId + 2 * i,
                    released=True,
                    actions=[final] if last else [],
                    nodePosition=NodePosition(
                        x=float(x),
                        y=float(y),
                        mapId=stitch.nodePosition.mapId,
                        allowedDeviationXy=0.5 * grid.cell_m,
                    ),
                )
            )
            edges.append(
                Edge(
                    edgeId=f"{prefix}-e{i}",
                    sequenceId=stitch.sequenceId + 2 * i - 1,
                    released=True,
                    startNodeId=nodes[-2].nodeId,
                    endNodeId=nodes[-1].nodeId,
                    actions=[],
                    length=float(path.cumulative[i] - path.cumulative[i - 1]),
                )
            )
        order = Order(
            **self._header(agv, "order"),
            orderId=current.orderId,
            orderUpdateId=update_id,
            nodes=nodes,
            edges=edges,
        )
        return order, path

    def _start_update(
        self: MasterCore, agv: AgvTwin, order: Order, path: Path, kind: str, task, dock
    ) -> Outgoing:
        """Send the update; the running order (and the task the AGV serves) stays the twin's
        until the AGV shows the update, the appended work waits in ``next_*``."""
        agv.prev_order, agv.order = agv.order, order
        self._own_actions(agv, order)  # its FINISHED is believed (Checks._action_refused)
        agv.next_kind, agv.next_task, agv.next_dock, agv.next_path = kind, task, dock, path
        agv.accepted, agv.resends = False, 0
        self.counts["order_updates"] += 1
        return self._send_order(agv, order)

    # ------------------------------------------------------------------ what follows
    def _promote(self: MasterCore, agv: AgvTwin, ended_task: int | None) -> None:
        """The inspection of the running task ended: the appended work is the AGV's now."""
        if not agv.next_kind or (agv.task is not None and agv.task != ended_task):
            return
        agv.task, agv.order_kind, agv.dock = agv.next_task, agv.next_kind, agv.next_dock
        agv.path, agv.path_s, agv.inspect_start_t = agv.next_path, 0.0, None
        agv.next_kind, agv.next_task, agv.next_dock, agv.next_path = "", None, None, None
        self.counts["updates_started"] += 1

    def _drop_next(self: MasterCore, agv: AgvTwin) -> None:
        """The appended task (not yet begun) goes back to the queue."""
        if agv.next_task is not None:
            task = self.tasks.get(agv.next_task)
            if task is not None and task.robot == agv.index and task.state is not TaskState.DONE:
                self._requeue(task)
        agv.next_kind, agv.next_task, agv.next_dock, agv.next_path = "", None, None, None

    def _update_rejected(self: MasterCore, agv: AgvTwin, why: str) -> None:
        """The AGV refused the update (or never took it): the task it carried goes back to
        the queue, the order the AGV runs is the twin's again, and the AGV backs off."""
        order, prev = agv.order, agv.prev_order
        assert order is not None
        self.counts["updates_rejected"] += 1
        log.info(
            "%s: update %d of order %s refused (%s)",
            agv.serial,
            order.orderUpdateId,
            order.orderId,
            why,
        )
        for node in order.nodes:
            for act in node.actions:
                tid = self._task_of_action.get(act.actionId)
                task = self.tasks.get(tid) if tid is not None else None
                if (
                    task is not None
                    and task.robot == agv.index
                    and task.state is not TaskState.DONE
                ):
                    self._requeue(task)
                if tid is not None and agv.task == tid:
                    agv.task, agv.order_kind, agv.path = None, "task", None
        self._drop_next(agv)
        if agv.order_kind == "charge" and agv.dock is not None:  # a promoted charge
            agv.order_kind, agv.dock, agv.path = "task", None, None
        agv.order, agv.prev_order = prev, None
        agv.accepted, agv.resends = prev is not None, 0
        self._back_off(agv, "order update refused")

    def _update_pending(self: MasterCore, agv: AgvTwin) -> bool:
        """An update sent and not shown yet by an AGV that runs its order."""
        o = agv.order
        return (
            o is not None
            and o.orderUpdateId > 0
            and agv.reported_order == o.orderId
            and agv.reported_update < o.orderUpdateId
        )
