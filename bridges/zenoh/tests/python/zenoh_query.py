"""One Zenoh query, as a client nobody here wrote: the eclipse-zenoh wheel's session.get.

usage: zenoh_query.py ENDPOINT KEY PAYLOAD|- [USER PASSWORD]

Prints one JSON object: {"opened": false, "error": ...} when the session could not be
opened (credentials refused), else {"opened": true, "replies": [{"ok": bool, "key": ...,
"payload": <JSON or text>}]}.
"""
import json
import sys

import zenoh


def main():
    endpoint, key, payload = sys.argv[1], sys.argv[2], sys.argv[3]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", "3000")
    conf.insert_json5("connect/exit_on_failure", "true")
    conf.insert_json5("scouting/multicast/enabled", "false")
    if len(sys.argv) > 5:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(sys.argv[4]))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(sys.argv[5]))
    try:
        session = zenoh.open(conf)
    except Exception as e:  # zenoh.ZError: the connection was refused
        print(json.dumps({"opened": False, "error": str(e)}))
        return

    def parse(b):
        text = b.to_string()
        try:
            return json.loads(text)
        except ValueError:
            return text

    replies = []
    args = {"timeout": 3.0}
    if payload != "-":
        args["payload"] = payload
    for r in session.get(key, **args):
        if r.ok is not None:
            replies.append({"ok": True, "key": str(r.ok.key_expr), "payload": parse(r.ok.payload)})
        else:
            replies.append({"ok": False, "payload": parse(r.err.payload)})
    session.close()
    print(json.dumps({"opened": True, "replies": replies}))


main()
