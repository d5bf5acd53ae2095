// vda-5050-lib's master controller (Siemens, MIT) driving gastwin's emulated AGVs
// (`python -m desim.fleet emulate`): the other direction of gastwin's interoperability test.
//
// usage: node master.js BROKER_URL SPEC_JSON
// SPEC_JSON: {"manufacturer": "gastwin", "mapId": "station", "serviceTime": 20,
//             "agvs": [{"serial": "agv0", "route": [{"nodeId": "c1-2", "x": 2.5, "y": 1.5}, ...],
//                       "update": [{"nodeId": ..., "x": ..., "y": ...}, ...]}, ...],
//             "timeoutMs": 60000}
// Each AGV gets one order along its route (all released) ending in an "inspect" action, and,
// once it has traversed the route's second node, an order update (same orderId,
// orderUpdateId 1) whose base starts at the order's last node and goes on along "update",
// ending in a second inspection. The library validates every state it receives against the
// VDA 5050 2.0 schemas (and drops an invalid one, printing "Drop inbound message"), tracks
// nodes, edges and actions of the stitched order, and reports the order processed.
// Prints one JSON line: per AGV the nodes traversed, the actions' last statuses, the
// orderProcessed events (error, by cancelation, active), plus the states seen and the
// messages the library dropped.
"use strict";
const { MasterController, Topic } = require("vda-5050-lib");

function orderPart(serial, mapId, points, firstSeq, orderUpdateId, action) {
    const nodes = points.map((p, i) => ({
        nodeId: p.nodeId,
        sequenceId: firstSeq + 2 * i,
        released: true,
        nodePosition: { x: p.x, y: p.y, mapId, allowedDeviationXy: 0.5 },
        actions: i === points.length - 1 ? [action] : [],
    }));
    const edges = [];
    for (let i = 1; i < nodes.length; i++) {
        edges.push({
            edgeId: `lib-${serial}-u${orderUpdateId}-e${i}`,
            sequenceId: firstSeq + 2 * i - 1,
            released: true,
            startNodeId: nodes[i - 1].nodeId,
            endNodeId: nodes[i].nodeId,
            actions: [],
        });
    }
    return { orderId: `lib-${serial}`, orderUpdateId, nodes, edges };
}

function inspect(serial, n, serviceTime) {
    return {
        actionType: "inspect",
        actionId: `lib-${serial}-inspect-${n}`,
        blockingType: "HARD",
        actionParameters: [
            { key: "serviceTime", value: serviceTime },
            { key: "kind", value: "gauge_reading" },
            { key: "taskId", value: n },
        ],
    };
}

async function main() {
    const [brokerUrl, specJson] = process.argv.slice(2);
    const spec = JSON.parse(specJson);
    const dropped = [];
    const error = console.error;
    console.error = (...args) => {
        const line = args.map(String).join(" ");
        if (line.includes("Drop inbound message")) dropped.push(line);
        error(...args);
    };
    const mc = new MasterController(
        { interfaceName: "uagv", transport: { brokerUrl }, vdaVersion: "2.0.0" },
        { targetAgvs: { manufacturer: spec.manufacturer } },
    );
    await mc.start();
    let states = 0;
    await mc.subscribe(Topic.State, { manufacturer: spec.manufacturer }, () => states++);
    const result = {};
    const pending = [];
    for (const agv of spec.agvs) {
        const agvId = { manufacturer: spec.manufacturer, serialNumber: agv.serial };
        const r = (result[agv.serial] = { nodes: [], actions: {}, processed: [], sent: [] });
        let updated = false;
        const last = agv.route.length - 1;
        pending.push(
            new Promise((resolve) => {
                const handler = {
                    onOrderProcessed(withError, byCancelation, active, ctx) {
                        r.processed.push({
                            error: withError ? withError.errorType : null,
                            byCancelation,
                            active,
                            orderUpdateId: ctx.order.orderUpdateId,
                        });
                        const final = agv.update ? 1 : 0;
                        if (withError || (!active && ctx.order.orderUpdateId === final)) resolve();
                    },
                    onNodeTraversed(node) {
                        r.nodes.push([node.nodeId, node.sequenceId]);
                        if (!updated && agv.update && r.nodes.length >= 2) {
                            updated = true;
                            const start = { nodeId: agv.route[last].nodeId, x: agv.route[last].x, y: agv.route[last].y };
                            const upd = orderPart(agv.serial, spec.mapId, [start, ...agv.update], 2 * last, 1,
                                inspect(agv.serial, 2, spec.serviceTime));
                            upd.nodes[0].actions = [];
                            mc.assignOrder(agvId, upd, handler).then((o) => r.sent.push(o && o.orderUpdateId));
                        }
                    },
                    onActionStateChanged(actionState) {
                        r.actions[actionState.actionId] = actionState.actionStatus;
                    },
                };
                const order = orderPart(agv.serial, spec.mapId, agv.route, 0, 0, inspect(agv.serial, 1, spec.serviceTime));
                mc.assignOrder(agvId, order, handler).then((o) => r.sent.push(o && o.orderUpdateId));
            }),
        );
    }
    const timeout = new Promise((resolve) => setTimeout(() => resolve("timeout"), spec.timeoutMs || 60000));
    const outcome = await Promise.race([Promise.all(pending), timeout]);
    console.log(JSON.stringify({ outcome: outcome === "timeout" ? "timeout" : "done", states, dropped, agvs: result }));
    await mc.stop();
    process.exit(0);
}

main().catch((err) => {
    console.error(err);
    process.exit(1);
});
