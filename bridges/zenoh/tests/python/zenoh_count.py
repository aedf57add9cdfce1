"""Count the state samples a `poise zenoh` bridge publishes, as a Zenoh client nobody here
wrote would: the eclipse-zenoh wheel subscribing to poise/**/state.

usage: zenoh_count.py ENDPOINT SECONDS KEYS [USER PASSWORD]

Waits for KEYS distinct keys, then prints one JSON object: per key, the samples counted
over SECONDS (after the first sample of that key), the first and last tick, the largest |theta| [rad], ticks missing, and the
encoding seen.
"""
import json
import sys
import threading
import time

import zenoh


def main():
    endpoint, seconds = sys.argv[1], float(sys.argv[2])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    want_keys = int(sys.argv[3])
    if len(sys.argv) > 5:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(sys.argv[4]))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(sys.argv[5]))
    lock = threading.Lock()
    keys = {}

    def on_sample(sample):
        now = time.monotonic()
        key = str(sample.key_expr)
        msg = json.loads(sample.payload.to_bytes())
        with lock:
            k = keys.setdefault(key, {"t0": now, "samples": 0, "first_tick": msg["tick"],
                                      "last_tick": None, "max_abs_theta_rad": 0.0,
                                      "missing_ticks": 0, "encoding": str(sample.encoding)})
            if now - k["t0"] > seconds:
                return
            if k["last_tick"] is not None and msg["tick"] != k["last_tick"] + 1:
                k["missing_ticks"] += max(0, msg["tick"] - k["last_tick"] - 1)
            k["last_tick"] = msg["tick"]
            k["samples"] += 1
            k["max_abs_theta_rad"] = max(k["max_abs_theta_rad"], abs(msg["theta_rad"]))

    session = zenoh.open(conf)
    sub = session.declare_subscriber("poise/**/state", on_sample)
    deadline = time.monotonic() + seconds + 10.0
    # Until every key seen has had its full window (and at least one key exists).
    while time.monotonic() < deadline:
        time.sleep(0.1)
        with lock:
            if len(keys) >= want_keys and all(
                time.monotonic() - k["t0"] > seconds for k in keys.values()
            ):
                break
    sub.undeclare()
    with lock:
        out = {}
        for key, k in keys.items():
            out[key] = {x: v for x, v in k.items() if x != "t0"}
            out[key]["rate_hz"] = k["samples"] / seconds
    session.close()
    print(json.dumps(out))


main()
