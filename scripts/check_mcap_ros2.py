#!/usr/bin/env python3
"""Decodes every message of an MCAP file with the reference ROS 2 decoder (mcap-ros2-support,
the library Foxglove's own tooling is built on) and prints a JSON summary.

It checks blindswitch recordings against an implementation that is not ours: if the `.msg`
schemas, the CDR encoding or the encapsulation header were off, decoding would fail here.

    python3 scripts/check_mcap_ros2.py recording.mcap
"""
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main(path: str) -> None:
    topics = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            t = topics.setdefault(channel.topic, {"schema": schema.name, "count": 0, "first": None})
            t["count"] += 1
            if t["first"] is None:
                fields = {}
                for name in decoded.__slots__:
                    value = getattr(decoded, name)
                    if isinstance(value, (bytes, bytearray)):
                        value = list(value)
                    elif not isinstance(value, (int, float, str, bool)):
                        value = list(value)
                    fields[name] = value
                t["first"] = fields
    print(json.dumps(topics))


if __name__ == "__main__":
    main(sys.argv[1])
