"""A remote monitor and tuning tool built on Zenoh's own Python binding (PyPI `eclipse-zenoh`)
and MCAP's ROS 2 decoder (`mcap-ros2-support`), independently of rtarm's code: it connects to
an rtarm-bridge, decodes what the bridge publishes with the schemas the bridge serves, makes
parameter queries and writes what it saw as JSON. Used by tests/tests/bridge.rs.

usage: zenoh_peer.py MODE ENDPOINT PREFIX OUT.json READY_FILE

MODE run:       subscribe to telemetry, joint_states, the decimated stream and the status;
                touch READY_FILE once subscribed and the bridge's liveliness token is seen;
                one second after the first telemetry message: params get, an accepted set
                (k-s=0.5;sigma1=5), a refused set (k-s=50); stop after the FINAL telemetry
                message (or 60 s).
MODE refusals:  no controller expected: a set, a malformed set, an unknown gain and a get,
                then the liveliness token again.

Network: peer mode, multicast and gossip scouting off, listening on nothing, connecting to
ENDPOINT only (loopback in the tests).
"""
import json
import struct
import sys
import threading
import time

import zenoh
from mcap_ros2._dynamic import generate_dynamic

FINAL = 1 << 3  # rtarm telemetry_flags::FINAL


def bits(v):
    return struct.unpack("<Q", struct.pack("<d", v))[0]


def open_session(endpoint):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


def query(session, selector, timeout=10.0):
    """Every reply to `selector`: ("ok", json or text) or ("err", text)."""
    out = []
    for reply in session.get(selector, timeout=timeout):
        if reply.ok is not None:
            payload = reply.ok.payload.to_bytes()
            try:
                out.append(["ok", json.loads(payload)])
            except ValueError:
                out.append(["ok", payload.decode()])
        else:
            out.append(["err", reply.err.payload.to_bytes().decode()])
    return out


def alive(session, prefix, timeout=10.0):
    keys = []
    for reply in session.liveliness().get(prefix + "/bridge", timeout=timeout):
        if reply.ok is not None:
            keys.append(str(reply.ok.key_expr))
    return keys


def wait_alive(session, prefix, limit_s=30.0):
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        keys = alive(session, prefix, timeout=2.0)
        if keys:
            return keys
        time.sleep(0.1)
    return []


def decoder(session, prefix, which, type_name):
    text = query(session, prefix + "/schema/" + which)
    assert text and text[0][0] == "ok", f"schema {which}: {text}"
    return generate_dynamic(type_name, text[0][1])[type_name], text[0][1]


def run(endpoint, prefix, out_path, ready):
    s = open_session(endpoint)
    out = {"liveliness": wait_alive(s, prefix)}
    tel_dec, out["telemetry_schema"] = decoder(s, prefix, "telemetry", "rtarm_msgs/msg/Telemetry")
    js_dec, _ = decoder(s, prefix, "joint_states", "sensor_msgs/msg/JointState")
    lock = threading.Lock()
    telemetry, decimated, status, joints, encodings = [], [], [], [], {}
    done = threading.Event()
    first = threading.Event()

    def on_telemetry(sample):
        m = tel_dec(sample.payload.to_bytes())
        with lock:
            encodings["telemetry"] = str(sample.encoding)
            telemetry.append({
                "seq": m.header.seq,
                "t_s": bits(m.t_s),
                "theta": [bits(v) for v in m.theta],
                "tau": [bits(v) for v in m.tau],
                "e": [bits(v) for v in m.e],
                "phi_hat": [bits(v) for v in m.phi_hat],
                "gains": [bits(v) for v in m.gains],
                "param_revision": m.param_revision,
                "flags": m.flags,
            })
        first.set()
        if m.flags & FINAL:
            done.set()

    def on_decimated(sample):
        m = tel_dec(sample.payload.to_bytes())
        with lock:
            decimated.append({"seq": m.header.seq, "t_s": m.t_s})

    def on_status(sample):
        with lock:
            status.append(json.loads(sample.payload.to_bytes()))

    def on_joints(sample):
        m = js_dec(sample.payload.to_bytes())
        with lock:
            encodings["joint_states"] = str(sample.encoding)
            joints.append({"name": list(m.name), "position": [bits(v) for v in m.position], "effort": [bits(v) for v in m.effort]})

    subs = [
        s.declare_subscriber(prefix + "/telemetry", on_telemetry),
        s.declare_subscriber(prefix + "/telemetry/decimated", on_decimated),
        s.declare_subscriber(prefix + "/status", on_status),
        s.declare_subscriber(prefix + "/joint_states", on_joints),
    ]
    # The subscriptions have to reach the bridge before the run starts.
    time.sleep(1.0)
    open(ready, "w").close()
    answers = {}
    if first.wait(60.0):
        time.sleep(1.0)
        answers["get"] = query(s, prefix + "/params")
        answers["accepted"] = query(s, prefix + "/params?k-s=0.5;sigma1=5")
        answers["refused"] = query(s, prefix + "/params?k-s=50")
        answers["get_after"] = query(s, prefix + "/params")
    done.wait(60.0)
    time.sleep(1.5)  # the last status message of the run
    with lock:
        out.update({
            "telemetry": telemetry,
            "decimated": decimated,
            "status": status,
            "joint_states": joints,
            "encodings": encodings,
            "params": answers,
        })
    for sub in subs:
        sub.undeclare()
    s.close()
    with open(out_path, "w") as f:
        json.dump(out, f)


def refusals(endpoint, prefix, out_path, ready):
    s = open_session(endpoint)
    out = {"liveliness": wait_alive(s, prefix)}
    open(ready, "w").close()
    out["set"] = query(s, prefix + "/params?k-s=0.5")
    out["not_a_number"] = query(s, prefix + "/params?k-s=fast")
    out["unknown_gain"] = query(s, prefix + "/params?kp=1")
    out["get"] = query(s, prefix + "/params")
    out["schema_unknown"] = query(s, prefix + "/schema/nothing")
    out["liveliness_after"] = alive(s, prefix)
    s.close()
    with open(out_path, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    mode, endpoint, prefix, out_path, ready = sys.argv[1:6]
    {"run": run, "refusals": refusals}[mode](endpoint, prefix, out_path, ready)
