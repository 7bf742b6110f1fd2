"""An independent reader for capstan's recordings: decodes every message of an MCAP file with
the Python `mcap` package and checks each channel's JSON (images must be PNG).

    python tests/read_mcap.py FILE.mcap [--every-channel]

With --every-channel (a mission recording), every channel but /model must have messages.
"""
import base64
import collections
import json
import sys

from mcap.reader import make_reader


def main(path, every_channel):
    counts = collections.Counter()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json", channel.topic
            assert schema.encoding == "jsonschema", schema.name
            json.loads(schema.data)
            body = json.loads(message.data)
            if schema.name == "foxglove.CompressedImage":
                assert body["format"] == "png"
                assert base64.b64decode(body["data"])[:8] == b"\x89PNG\r\n\x1a\n"
            counts[channel.topic] += 1
        summary = reader.get_summary()
        metadata = [m.name for m in reader.iter_metadata()]
    assert "capstan" in metadata, metadata
    print(f"{path}: {sum(counts.values())} messages on {len(counts)} of {len(summary.channels)} channels, "
          f"{len(summary.chunk_indexes)} chunks; all decoded")
    for topic in sorted(counts):
        print(f"  {topic:24} {counts[topic]}")
    missing = {c.topic for c in summary.channels.values()} - set(counts) - {"/model"}
    assert not (every_channel and missing), f"no messages on {missing}"


if __name__ == "__main__":
    main(sys.argv[1], "--every-channel" in sys.argv[2:])
