"""A Foxglove WebSocket client (subprotocol foxglove.sdk.v1) on the `websockets` wheel, for
the tests of `poise foxglove` (tests/tests/foxglove.rs). Each command runs one scenario
against ws://HOST:PORT and prints one JSON object with what it saw.

    foxglove_client.py URL probe
    foxglove_client.py URL stream TOPIC SECONDS
    foxglove_client.py URL get [NAME...]
    foxglove_client.py URL set NAME JSON_VALUE [NAME JSON_VALUE...]
    foxglove_client.py URL bad
    foxglove_client.py URL slow TOPIC STALL_SECONDS
"""

import asyncio
import json
import socket
import struct
import sys
import time
from urllib.parse import urlparse

from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


async def open_client(url, **kw):
    ws = await connect(url, subprotocols=[SUBPROTOCOL], **kw)
    assert ws.subprotocol == SUBPROTOCOL, ws.subprotocol
    return ws


async def handshake(ws):
    """serverInfo first, then the advertisements: (serverInfo, {topic: channel})."""
    first = json.loads(await ws.recv())
    channels = {}
    deadline = time.monotonic() + 5
    while len(channels) < 3 and time.monotonic() < deadline:
        try:
            m = await asyncio.wait_for(ws.recv(), 1)
        except asyncio.TimeoutError:
            break
        if isinstance(m, str):
            j = json.loads(m)
            if j.get("op") == "advertise":
                for c in j["channels"]:
                    channels[c["topic"]] = c
    return first, channels


def decode(frame):
    """A message-data frame: (subscription id, log time, JSON payload)."""
    op, sub, log_time = struct.unpack_from("<BIQ", frame)
    assert op == MESSAGE_DATA, op
    return sub, log_time, json.loads(frame[13:])


async def subscribe(ws, channels, topic, sub_id=1):
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": sub_id, "channelId": channels[topic]["id"]}]}))


async def collect(ws, seconds, on_data=None, statuses=None, replies=None):
    """Read for `seconds`: data frames to on_data, status and parameterValues aside."""
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return
        try:
            m = await asyncio.wait_for(ws.recv(), left)
        except asyncio.TimeoutError:
            return
        if isinstance(m, bytes):
            if on_data:
                on_data(decode(m))
        else:
            j = json.loads(m)
            if j.get("op") == "status" and statuses is not None:
                statuses.append(j)
            elif j.get("op") == "parameterValues" and replies is not None:
                replies.append(j)


class Ticks:
    """Counts state messages and checks that their ticks follow one another."""

    def __init__(self):
        self.ticks = []
        self.t0 = None
        self.t1 = None

    def __call__(self, msg):
        _, _, payload = msg
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = now
        self.t1 = now
        # A gains message has no tick: its gain id stands in.
        self.ticks.append(payload.get("tick", payload.get("gain_id")))

    def summary(self):
        t = self.ticks
        gaps = [[a, b] for a, b in zip(t, t[1:]) if b != a + 1]
        span = (self.t1 - self.t0) if len(t) > 1 else 0.0
        return {"count": len(t), "span_s": span,
                "rate_per_s": (len(t) - 1) / span if span > 0 else 0.0,
                "gaps": gaps[:20], "gap_count": len(gaps),
                "first": t[0] if t else None, "last": t[-1] if t else None}


async def probe(url):
    ws = await open_client(url)
    info, channels = await handshake(ws)
    await ws.close()
    return {"serverInfo": info, "channels": channels}


async def stream(url, topic, seconds):
    ws = await open_client(url)
    _, channels = await handshake(ws)
    await subscribe(ws, channels, topic)
    ticks = Ticks()
    payloads = []

    def on(m):
        ticks(m)
        if len(payloads) < 3:
            payloads.append(m[2])
    await collect(ws, float(seconds), on_data=on)
    await ws.close()
    return {**ticks.summary(), "sample": payloads}


async def get(url, names):
    ws = await open_client(url)
    await handshake(ws)
    await ws.send(json.dumps({"op": "getParameters", "parameterNames": names, "id": "get-1"}))
    statuses, replies = [], []
    end = time.monotonic() + 5
    while not replies and time.monotonic() < end:
        await collect(ws, 0.2, statuses=statuses, replies=replies)
    await collect(ws, 0.3, statuses=statuses, replies=replies)
    await ws.close()
    return {"replies": replies, "statuses": statuses}


async def set_(url, pairs):
    ws = await open_client(url)
    await handshake(ws)
    params = [{"name": n, "value": json.loads(v)} for n, v in pairs]
    await ws.send(json.dumps({"op": "setParameters", "parameters": params, "id": "set-1"}))
    statuses, replies = [], []
    end = time.monotonic() + 10
    while not replies and time.monotonic() < end:
        await collect(ws, 0.2, statuses=statuses, replies=replies)
    await collect(ws, 0.3, statuses=statuses, replies=replies)
    await ws.close()
    return {"replies": replies, "statuses": statuses}


async def bad(url):
    """Malformed frames and requests; then the same connection must still stream."""
    ws = await open_client(url)
    _, channels = await handshake(ws)
    frames = [
        "this is not JSON",
        "{\"op\": ",
        json.dumps({"op": "noSuchOperation"}),
        json.dumps({"op": "subscribe"}),
        json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": 999999}]}),
        b"\xff\x00\x01",
        json.dumps({"op": "getParameters", "parameterNames": ["poise.nope"], "id": "g"}),
        json.dumps({"op": "setParameters", "parameters": [
            {"name": "poise.nope", "value": 1},
            {"name": "poise.armed", "value": "yes"},
            {"name": "poise.gains", "value": "1 2 3 4"},
            {"name": "poise.reference_rad", "value": [1, 2]},
            {"name": "poise.controller", "value": 3}], "id": "s"}),
    ]
    statuses, replies = [], []
    for f in frames:
        await ws.send(f)
        await collect(ws, 0.3, statuses=statuses, replies=replies)
    await collect(ws, 1.0, statuses=statuses, replies=replies)
    await subscribe(ws, channels, next(t for t in channels if t.endswith("/state")))
    ticks = Ticks()
    await collect(ws, 2.0, on_data=ticks)
    await ws.close()
    return {"statuses": statuses, "replies": replies, "after": ticks.summary(),
            "raw_frame": await raw_frame(url)}


async def raw_frame(url):
    """A frame that breaks RFC 6455 (reserved opcode 0xB, unmasked) on a connection of its
    own: how the bridge ends that connection."""
    ws = await open_client(url)
    await handshake(ws)
    ws.transport.write(b"\x8b\x05hello")
    try:
        while True:
            await asyncio.wait_for(ws.recv(), 5)
    except ConnectionClosed as e:
        rcvd = e.rcvd
        return {"closed": True, "code": rcvd.code if rcvd else None,
                "reason": rcvd.reason if rcvd else None}
    except asyncio.TimeoutError:
        return {"closed": False}


async def slow(url, topic, stall):
    """One client stops reading for `stall` s while another keeps up."""
    host, port = urlparse(url).hostname, urlparse(url).port
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    # A small receive window, so the bridge's queue (not the kernel's buffers) fills.
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((host, port))
    stalled = await open_client(url, sock=s, max_queue=4)
    _, channels = await handshake(stalled)
    await subscribe(stalled, channels, topic)
    good = await open_client(url)
    _, channels_good = await handshake(good)
    await subscribe(good, channels_good, topic)
    ticks = Ticks()
    # `stalled` is not read at all meanwhile: websockets stops reading its socket.
    await collect(good, float(stall), on_data=ticks)
    late = Ticks()
    await collect(stalled, 2.0, on_data=late)
    alive = Ticks()
    await collect(stalled, 1.0, on_data=alive)
    await good.close()
    await stalled.close()
    return {"good": ticks.summary(), "stalled_catch_up": late.summary(),
            "stalled_after": alive.summary()}


def main(argv):
    url, cmd, rest = argv[1], argv[2], argv[3:]
    if cmd == "probe":
        out = probe(url)
    elif cmd == "stream":
        out = stream(url, rest[0], rest[1])
    elif cmd == "get":
        out = get(url, rest)
    elif cmd == "set":
        out = set_(url, list(zip(rest[0::2], rest[1::2])))
    elif cmd == "bad":
        out = bad(url)
    elif cmd == "slow":
        out = slow(url, rest[0], float(rest[1]))
    else:
        raise SystemExit(f"unknown command {cmd}")
    print(json.dumps(asyncio.run(out)))


if __name__ == "__main__":
    main(sys.argv)
