// Virtual AGVs of Siemens' vda-5050-lib (MIT) for gastwin's interoperability test.
//
// usage: node agvs.js BROKER_URL TIME_LAPSE SPEC_JSON
// SPEC_JSON: {"manufacturer": "...", "agvs": [{"serial": "agv0", "x": 1.5, "y": 2.5}, ...],
//             "mapId": "station", "speed": 1.0}
// An AGV may carry its own "manufacturer" (default: the spec's) and "theta" (default 0), in
// its map's frame (a site's fleet file maps that frame onto gastwin's station).
// An AGV may carry "refuseKinds": the inspection kinds it cannot do (e.g. ["alarm"]: no gas
// sensor); the library then rejects an order with such an inspect action (its
// isActionExecutable check: an orderError "order action is not executable", naming the
// orderId), a rejection as deterministic as the order itself.
// Each AGV is an AgvController with a VirtualAgvAdapter extended by an "inspect" node action
// (RUNNING for its "serviceTime" parameter, then FINISHED). The library validates every order
// against the VDA 5050 2.0 schemas and its control logic, and rejects invalid ones.
"use strict";
const { AgvController, VirtualAgvAdapter, ActionStatus } = require("vda-5050-lib");

class InspectingAgvAdapter extends VirtualAgvAdapter {
    get actionDefinitions() {
        return [
            ...super.actionDefinitions,
            {
                actionType: "inspect",
                actionScopes: "node",
                actionParameterConstraints: {
                    serviceTime: (v) => typeof v === "number" && v >= 0,
                    taskId: (v) => typeof v === "number",
                    kind: (v) =>
                        typeof v === "string" && !(this.options.refuseKinds || []).includes(v),
                },
                transitions: {
                    ON_INIT: { next: ActionStatus.Running },
                    ON_CANCEL: {},
                    [ActionStatus.Running]: { durationTime: ["serviceTime", 1], next: ActionStatus.Finished },
                    [ActionStatus.Finished]: { resultDescription: () => "inspected" },
                    [ActionStatus.Failed]: { errorDescription: () => "inspection failed" },
                },
            },
        ];
    }
}

async function main() {
    const [brokerUrl, lapse, specJson] = process.argv.slice(2);
    const spec = JSON.parse(specJson);
    const controllers = [];
    for (const a of spec.agvs) {
        const c = new AgvController(
            { manufacturer: a.manufacturer || spec.manufacturer, serialNumber: a.serial },
            { interfaceName: "uagv", transport: { brokerUrl }, vdaVersion: "2.0.0" },
            { agvAdapterType: InspectingAgvAdapter, publishStateInterval: 500 },
            {
                initialPosition: {
                    mapId: spec.mapId,
                    x: a.x,
                    y: a.y,
                    theta: a.theta || 0,
                    lastNodeId: a.node,
                },
                vehicleSpeed: spec.speed,
                timeLapse: Number(lapse),
                tickRate: 20,
                refuseKinds: a.refuseKinds || [],
            },
        );
        await c.start();
        controllers.push(c);
    }
    console.log("ready");
    const stop = async () => {
        for (const c of controllers) {
            await c.stop();
        }
        process.exit(0);
    };
    process.on("SIGTERM", stop);
    process.on("SIGINT", stop);
}

main().catch((err) => {
    console.error(err);
    process.exit(1);
});
