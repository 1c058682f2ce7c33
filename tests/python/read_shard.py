"""Reads an h2r shard with the official MCAP reader and decodes every message with
mcap-protobuf-support, printing what it found as JSON (checked by tests/shard_crosscheck.rs)."""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    counts = {}
    seeds = []
    outcomes = []
    points = 0
    joints_sum = 0.0
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        stats = summary.statistics
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/episode/info":
                seeds.append(decoded.seed)
            elif channel.topic == "/episode/outcome":
                outcomes.append(decoded.status)
            elif channel.topic == "/camera/points":
                assert decoded.point_stride == 13, decoded.point_stride
                assert [x.name for x in decoded.fields] == ["x", "y", "z", "label"]
                points += len(decoded.data) // decoded.point_stride
            elif channel.topic == "/robot/state":
                assert len(decoded.joints) == 9
                joints_sum += sum(decoded.joints)
            elif channel.topic == "/tf":
                assert all(t.parent_frame_id == "world" for t in decoded.transforms)
            elif channel.topic == "/scene":
                assert any(e.id == "object" and e.triangles for e in decoded.entities)
    print(json.dumps({
        "messages": sum(counts.values()),
        "statistics_messages": stats.message_count,
        "chunks": stats.chunk_count,
        "counts": counts,
        "seeds": seeds,
        "outcomes": outcomes,
        "points": points,
        "joints_sum": joints_sum,
        "metadata": sorted(metadata),
    }))


if __name__ == "__main__":
    main(sys.argv[1])
