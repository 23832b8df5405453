"""An independent ground station for the interop test: pymavlink listens where QGroundControl would
(udpin), decodes what the companion sends through the simulated FC, and talks back (parameter list,
a parameter set, MAV_CMD_USER_1). Prints one JSON object with what it saw.

usage: python3 gcs.py PORT TIMEOUT_S
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"  # STATUSTEXT chunk fields and signing need MAVLink 2 framing
from pymavlink import mavutil  # noqa: E402

port, timeout = int(sys.argv[1]), float(sys.argv[2])
m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common")
seen = {"heartbeat": None, "params": {}, "param_count": None, "acks": [], "texts": [], "named": [],
        "fc_heartbeat": False}
asked = False
deadline = time.time() + timeout
while time.time() < deadline:
    msg = m.recv_match(blocking=True, timeout=0.5)
    if msg is None or msg.get_type() == "BAD_DATA":
        continue
    kind, comp = msg.get_type(), msg.get_srcComponent()
    if kind == "HEARTBEAT" and comp == 1:
        seen["fc_heartbeat"] = True
    if comp != 191:
        continue
    if kind == "HEARTBEAT":
        seen["heartbeat"] = {"type": msg.type, "autopilot": msg.autopilot, "base_mode": msg.base_mode,
                             "system_status": msg.system_status, "system": msg.get_srcSystem()}
        if not asked:
            asked = True
            m.mav.param_request_list_send(1, 191)
            m.mav.param_set_send(1, 191, b"TAL_MAX_SPD", 1.2, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            m.mav.command_long_send(1, 191, mavutil.mavlink.MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0)
    elif kind == "PARAM_VALUE":
        pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        seen["params"][pid] = msg.param_value
        seen["param_count"] = msg.param_count
    elif kind == "COMMAND_ACK":
        seen["acks"].append([msg.command, msg.result])
    elif kind == "STATUSTEXT":
        seen["texts"].append(msg.text)
    elif kind == "NAMED_VALUE_FLOAT":
        name = msg.name if isinstance(msg.name, str) else msg.name.decode()
        seen["named"].append([name, msg.value])
    done = (seen["acks"] and seen["param_count"] and len(seen["params"]) >= seen["param_count"]
            and any(t.startswith("heap ") for t in seen["texts"])
            and all(any(n == want for n, _ in seen["named"]) for want in ("HEAP_ID", "HEAP_VOL", "HEAP_SIG")))
    if done:
        break
print(json.dumps(seen))
