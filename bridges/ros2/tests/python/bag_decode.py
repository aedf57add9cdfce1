#!/usr/bin/env python3
"""Decode every message of a ROS 2 bag (MCAP, profile ros2) with mcap-ros2-support, the
reader rosbag2's MCAP plugin and Foxglove share, from the schemas the file carries. One
JSON line per message: topic, schema, log time and the decoded fields; then a summary."""

import json
import math
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def plain(v):
    if hasattr(v, "__slots__") and not isinstance(v, (str, bytes)):
        return {k: plain(getattr(v, k)) for k in v.__slots__}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def main():
    path = sys.argv[1]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        counts = {}
        qos = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            qos[channel.topic] = channel.metadata.get("offered_qos_profiles", "")
            print(json.dumps({"topic": channel.topic, "schema": schema.name,
                              "encoding": [schema.encoding, channel.message_encoding],
                              "log_time": message.log_time, "msg": plain(decoded)}))
    print(json.dumps({"summary": {"profile": header.profile, "counts": counts, "qos": qos}}))


if __name__ == "__main__":
    main()
