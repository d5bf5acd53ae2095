"""Turning decisions into VDA 5050 messages: orders along planned paths, cancelOrder.

A mixin of :class:`desim.fleet.master.MasterCore`. A task becomes an order whose nodes are the
corners of the exact shortest path from where the AGV stands (its first node), ending in the
node action ``inspect`` (blocking HARD; parameters taskId, kind, serviceTime, point); charging
is an order to a dock ending in ``startCharging``. Node ids name grid cells (``c{row}-{col}``),
sequence ids count 0, 2, 4, ... for nodes and 1, 3, ... for edges, everything released.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from desim.fleet.common import Outgoing, path_to, topic
from desim.fleet.messages import (
    Action,
    ActionParameter,
    Edge,
    InstantActions,
    Node,
    NodePosition,
    Order,
    dump,
)
from desim.records import Task, TaskState
from planning import Path

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore
    from desim.fleet.twin import AgvTwin

__all__ = ["Orders"]


class Orders:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: the orders it sends."""

    def _header(self: MasterCore, agv: AgvTwin, sub: str) -> dict:
        return self._headers.header(agv.serial, sub, self.now, agv.manufacturer)

    def _order(self: MasterCore, agv: AgvTwin, goal_cell, final: Action) -> tuple[Order, Path]:
        path = path_to(self.station, (agv.x, agv.y), goal_cell)
        self._zone_guard(agv, path.waypoints)  # never into a restricted zone (zones.py)
        grid = self.station.grid
        self._order_seq += 1
        order_id = f"{agv.serial}-{self._order_seq}"
        nodes, edges = [], []
        frame = self.frame
        for i, (x, y) in enumerate(path.waypoints):
            r, c = grid.cell_at_xy(float(x), float(y))
            # the AGVs' map frame (issue 28): positions go out as the AGV reports them
            ax, ay = (float(x), float(y)) if frame is None else frame.to_agv(float(x), float(y))
            last = i == len(path.waypoints) - 1
            nodes.append(
                Node(
                    nodeId=f"c{r}-{c}" if i else f"{order_id}-start",
                    sequenceId=2 * i,
                    released=True,
                    actions=[final] if last else [],
                    nodePosition=NodePosition(
                        x=ax, y=ay, mapId=self.map_id, allowedDeviationXy=0.5 * grid.cell_m
                    ),
                )
            )
            if i:
                prev = nodes[-2]
                edges.append(
                    Edge(
                        edgeId=f"{order_id}-e{i}",
                        sequenceId=2 * i - 1,
                        released=True,
                        startNodeId=prev.nodeId,
                        endNodeId=nodes[-1].nodeId,
                        actions=[],
                        length=float(path.cumulative[i] - path.cumulative[i - 1]),
                    )
                )
        order = Order(
            **self._header(agv, "order"),
            orderId=order_id,
            orderUpdateId=0,
            nodes=nodes,
            edges=edges,
        )
        return order, path

    def _next_id(self: MasterCore, agv: AgvTwin, append: bool) -> str:
        """The prefix of the next order's action ids (of the update's, with ``append``)."""
        if append and agv.order is not None:
            return f"{agv.order.orderId}-u{agv.order.orderUpdateId + 1}"
        return f"{agv.serial}-{self._order_seq + 1}"

    def _task_order(
        self: MasterCore, agv: AgvTwin, task: Task, wall: float | None, append: bool = False
    ) -> Outgoing:
        """The order that takes ``agv`` to ``task``; with ``append``, the update of its
        running order that appends the task (:mod:`desim.fleet.updates`)."""
        order_id_next = self._next_id(agv, append)
        action = Action(
            actionType="inspect",
            actionId=f"{order_id_next}-inspect-t{task.id}",
            blockingType="HARD",
            actionDescription=f"inspect point {task.point} ({task.kind})",
            actionParameters=[
                ActionParameter(key="taskId", value=task.id),
                ActionParameter(key="kind", value=task.kind),
                ActionParameter(key="serviceTime", value=float(task.remaining_s)),
                ActionParameter(key="point", value=task.point),
            ],
        )
        # the order first (it may fail: no path), then the task changes hands
        cell = self.station.points[task.point].cell
        order, path = (self._update if append else self._order)(agv, cell, action)
        self._task_of_action[action.actionId] = task.id
        self.queue.remove(task)
        task.state = TaskState.ASSIGNED
        task.robot = agv.index
        if append:
            return self._start_update(agv, order, path, "task", task.id, None)
        agv.task, agv.order_kind, agv.dock = task.id, "task", None
        return self._start(agv, order, path, wall)

    def _charge_order(
        self: MasterCore, agv: AgvTwin, wall: float | None, append: bool = False
    ) -> Outgoing:
        dock = self._choose_dock(agv)
        action = Action(
            actionType="startCharging",
            actionId=f"{self._next_id(agv, append)}-charge",
            blockingType="HARD",
        )
        if append:
            order, path = self._update(agv, self.station.docks[dock], action)
            self.counts["charge_orders"] += 1
            return self._start_update(agv, order, path, "charge", None, dock)
        order, path = self._order(agv, self.station.docks[dock], action)
        agv.task, agv.order_kind, agv.dock = None, "charge", dock
        self.counts["charge_orders"] += 1
        return self._start(agv, order, path, wall)

    def _choose_dock(self: MasterCore, agv: AgvTwin) -> int:
        claims = [0] * len(self.station.docks)
        for o in self.agvs:
            if o is not agv and o.dock is not None and (o.order_kind == "charge" or o.charging):
                claims[o.dock] += 1
        cell = self.station.grid.cell_at_xy(agv.x, agv.y)
        return min(
            range(len(claims)),
            key=lambda i: (
                claims[i],
                float(self.station.distances.field(self.station.docks[i])[cell]),
                i,
            ),
        )

    def _start(
        self: MasterCore, agv: AgvTwin, order: Order, path: Path, wall: float | None
    ) -> Outgoing:
        agv.order, agv.path, agv.path_s = order, path, 0.0
        self._own_actions(agv, order)
        agv.inspect_start_t = None
        if wall is not None and agv.free_wall is not None:
            self.dispatch_latency_s.append(max(wall - agv.free_wall, 0.0))
        agv.free_wall = None
        agv.accepted, agv.resends = False, 0
        self.counts["orders"] += 1
        return self._send_order(agv, order)

    def _own_actions(self: MasterCore, agv: AgvTwin, order: Order) -> None:
        """Remember whose each of the order's actions is (its orderId and AGV): a status the
        AGV reports for an action is believed only for these (:meth:`Checks._action_refused`)."""
        for n in order.nodes:
            for a in n.actions:
                self._action_owner[a.actionId] = (order.orderId, agv.serial)

    def _send_order(self: MasterCore, agv: AgvTwin, order: Order, resend: bool = False) -> Outgoing:
        if resend:  # a new headerId and timestamp, same order
            order = order.model_copy(update=self._header(agv, "order"))
        agv.order_sent_t = self.now
        agv.order_times.append(self.now)
        version = self.vda_version(agv)
        payload = dump(order, version)
        if self.durable:  # the store writes it before it is published
            task = agv.next_task if agv.next_kind else agv.task  # an update's: what it appends
            self._orders_out.append(
                (order.orderId, order.orderUpdateId, agv.serial, task, payload.decode())
            )
        return Outgoing(topic(agv.manufacturer, agv.serial, "order", version), payload, "order")

    def _cancel(self: MasterCore, agv: AgvTwin, then: int | None = None) -> Outgoing:
        """cancelOrder to ``agv``: its order stays the twin's until the AGV confirms the
        cancel (:meth:`FleetTwin._cancel_outcome`); ``then``: the task it takes after."""
        self.counts["cancels"] += 1
        cancel = Action(
            actionType="cancelOrder",
            actionId=f"{agv.serial}-cancel-{self.counts['cancels']}",
            blockingType="HARD",
        )
        msg = InstantActions(
            **self._header(agv, "instantActions"), actions=[cancel], instantActions=[cancel]
        )
        agv.cancel_id = msg.actions[0].actionId
        agv.instant_sent.add(agv.cancel_id)
        agv.cancel_order = agv.order.orderId if agv.order is not None else ""
        agv.cancel_sent_t = self.now
        agv.preempt_for = then
        version = self.vda_version(agv)
        return Outgoing(
            topic(agv.manufacturer, agv.serial, "instantActions", version),
            dump(msg, version),
            "instantActions",
        )
