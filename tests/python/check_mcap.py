"""Reads a fleetloc recording with the reference Python `mcap` library (not fleetloc's reader) and
checks it against the mission report that says what was written. Prints one JSON line of findings;
exits non-zero with the reason on the first check that fails.

    check_mcap.py FILE.mcap REPORT.json        a finished recording
    check_mcap.py --truncated FILE.mcap        a file whose writer was killed: stream what is there
"""
import base64
import collections
import json
import sys

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message


def fail(why):
    print(f"check_mcap: {why}", file=sys.stderr)
    sys.exit(1)


FOXGLOVE = {
    "pose": "foxglove.PoseInFrame",
    "laser": "foxglove.LaserScan",
    "camera": "foxglove.CompressedImage",
}


def expected_schema(topic):
    if topic == "/tf":
        return "foxglove.FrameTransform"
    if topic == "/log":
        return "foxglove.Log"
    last = topic.rsplit("/", 1)[-1]
    return FOXGLOVE.get(last, "fleetloc.")


def finished(path, report_path):
    report = json.load(open(report_path))
    recording = report.get("recording") or fail("the report has no recording section")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary() or fail("no summary section: the file was not finished")
        counts = collections.Counter()
        last_log = {}
        frame_formats = set()
        laser_beams = set()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.message_encoding != "json" or schema.encoding != "jsonschema":
                fail(f"{channel.topic}: encoding {channel.message_encoding}/{schema.encoding}")
            want = expected_schema(channel.topic)
            if not schema.name.startswith(want):
                fail(f"{channel.topic}: schema {schema.name}, expected {want}")
            data = json.loads(message.data)
            counts[channel.topic] += 1
            if message.log_time < last_log.get(channel.topic, 0):
                fail(f"{channel.topic}: log times go back")
            last_log[channel.topic] = message.log_time
            if schema.name == "foxglove.CompressedImage":
                frame_formats.add(data["format"])
                head = base64.b64decode(data["data"])[:8]
                if data["format"] == "jpeg" and head[:2] != b"\xff\xd8":
                    fail("a jpeg frame without the JPEG magic")
                if data["format"] == "png" and head != b"\x89PNG\r\n\x1a\n":
                    fail("a png frame without the PNG magic")
            if schema.name == "foxglove.LaserScan":
                laser_beams.add(len(data["ranges"]))
        if dict(counts) != recording["messages"]:
            diff = {t: (counts.get(t), recording["messages"].get(t)) for t in set(counts) | set(recording["messages"])
                    if counts.get(t) != recording["messages"].get(t)}
            fail(f"message counts differ from the report (file, report): {diff}")
        if summary.statistics.message_count != sum(counts.values()):
            fail("the summary's statistics disagree with the messages read")
        attachments = [a.name for a in reader.iter_attachments()]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        mission = [json.loads(m.data)["state"] for _, _, m in reader.iter_messages(topics=["/mission"])]
    print(json.dumps({
        "topics": sorted(counts),
        "schemas": sorted({s.name for s in summary.schemas.values()}),
        "messages": sum(counts.values()),
        "chunks": len(summary.chunk_indexes),
        "attachments": attachments,
        "metadata": metadata,
        "mission_states": mission,
        "frame_formats": sorted(frame_formats),
        "laser_beams": sorted(laser_beams),
    }))


def truncated(path):
    """Streams records until the file ends mid-record: what a reader gets of a killed recording."""
    messages = 0
    last_log_ns = 0
    complete = True
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, Message):
                    messages += 1
                    last_log_ns = max(last_log_ns, record.log_time)
        except (McapError, EOFError, ValueError):
            complete = False
    print(json.dumps({"messages": messages, "last_log_ns": last_log_ns, "complete": complete}))


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--truncated":
        truncated(sys.argv[2])
    elif len(sys.argv) == 3:
        finished(sys.argv[1], sys.argv[2])
    else:
        fail(__doc__)
