"""Reads an rtarm MCAP recording with MCAP's own Python reader and ROS 2 decoder (PyPI
`mcap`, `mcap-ros2-support`), independently of rtarm's code, and prints what it found as
JSON: the channels with their schema and encodings, every decoded message as a dict of its
fields (floats as their IEEE-754 bit patterns, so the comparison is exact), the metadata
records and the attachments. Used by tests/tests/mcap_reader.rs.

usage: mcap_reference.py FILE.mcap
"""
import json
import struct
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def plain(v):
    if isinstance(v, float):
        return {"f64": struct.unpack("<Q", struct.pack("<d", v))[0]}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if hasattr(v, "__slots__"):
        return {k: plain(getattr(v, k)) for k in v.__slots__}
    return v


def main(path):
    out = {"channels": {}, "messages": [], "metadata": {}, "attachments": []}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for ch in summary.channels.values():
            sch = summary.schemas[ch.schema_id]
            out["channels"][ch.topic] = {
                "schema": sch.name,
                "schema_encoding": sch.encoding,
                "message_encoding": ch.message_encoding,
                "count": summary.statistics.channel_message_counts.get(ch.id, 0),
            }
        out["chunks"] = len(summary.chunk_indexes)
        out["compression"] = sorted({c.compression for c in summary.chunk_indexes})
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            out["messages"].append({
                "topic": channel.topic,
                "sequence": message.sequence,
                "log_time": message.log_time,
                "msg": plain(msg),
            })
        for md in reader.iter_metadata():
            out["metadata"][md.name] = dict(md.metadata)
        for a in reader.iter_attachments():
            out["attachments"].append({"name": a.name, "media_type": a.media_type, "data": a.data.decode()})
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
