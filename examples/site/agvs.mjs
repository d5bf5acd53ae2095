// The site walk-through's AGVs: Siemens' vda-5050-lib (MIT) virtual AGVs, each with its OWN
// broker account (the credentials `python -m desim.fleet acl` wrote).
//
// usage: node examples/site/agvs.mjs SPEC_JSON CREDENTIALS_DIR [TIME_LAPSE]
//   SPEC_JSON: examples/site/agvs.json (mapId, speed, each AGV's manufacturer, serial and start
//              pose in its own map frame)
//   CREDENTIALS_DIR: the acl command's --out DIR; AGV m/s reads DIR/clients/m+s.json (broker
//              URL, user name and password, or client certificate and key for mutual TLS)
//   TIME_LAPSE: simulated seconds per wall second (give the master the same --speed)
//
// The library comes from the interoperability test's pinned install:
//   npm ci --no-audit --no-fund --prefix tests/desim/fleet/interop
// Each AGV runs gastwin's "inspect" node action (RUNNING for its serviceTime, then FINISHED).
// It prints "ready" when every AGV is connected; SIGINT/SIGTERM stop them (OFFLINE, then off).
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";
import path from "node:path";

const require = createRequire(new URL("../../tests/desim/fleet/interop/package.json", import.meta.url));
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
                    kind: (v) => typeof v === "string",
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

function transport(credentialsDir, manufacturer, serial) {
    const file = path.join(credentialsDir, "clients", `${manufacturer}+${serial}.json`);
    let cred;
    try {
        cred = JSON.parse(readFileSync(file, "utf8"));
    } catch (err) {
        throw new Error(`${file}: cannot read the AGV's credentials (${err.code || err.name})`);
    }
    const t = { brokerUrl: cred.broker };
    if (cred.password !== undefined) {
        t.username = cred.username;
        t.password = cred.password;
    } else {
        t.tlsOptions = {
            cert: readFileSync(cred.cert),
            key: readFileSync(cred.key),
            ca: readFileSync(cred.ca_file),
            rejectUnauthorized: true,
        };
    }
    return t;
}

async function main() {
    const [specFile, credentialsDir, lapse = "1"] = process.argv.slice(2);
    if (!specFile || !credentialsDir) {
        console.error("error: usage: node examples/site/agvs.mjs SPEC_JSON CREDENTIALS_DIR [TIME_LAPSE]");
        process.exit(2);
    }
    const spec = JSON.parse(readFileSync(specFile, "utf8"));
    const controllers = [];
    for (const a of spec.agvs) {
        const c = new AgvController(
            { manufacturer: a.manufacturer, serialNumber: a.serial },
            { interfaceName: "uagv", transport: transport(credentialsDir, a.manufacturer, a.serial), vdaVersion: "2.0.0" },
            { agvAdapterType: InspectingAgvAdapter, publishStateInterval: 1000 },
            {
                initialPosition: { mapId: spec.mapId, x: a.x, y: a.y, theta: a.theta || 0, lastNodeId: a.node },
                vehicleSpeed: spec.speed,
                timeLapse: Number(lapse),
                tickRate: 20,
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
    console.error(`error: ${err.message || err}`);
    process.exit(1);
});
