"""Reads an MCAP file with the independent `mcap` Python package and prints,
as JSON, its schemas, channels, message counts and whether each channel's
log times never go back. A file cut short (a killed recorder) is read up to
where it ends; the error that ended it is reported."""
import json
import sys

from mcap.reader import NonSeekingReader

out = {"schemas": {}, "channels": {}, "error": None, "metadata": {}}
last = {}
with open(sys.argv[1], "rb") as f:
    reader = NonSeekingReader(f, validate_crcs=True)
    try:
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None:
                out["schemas"][schema.name] = schema.encoding
            c = out["channels"].setdefault(
                channel.topic,
                {"schema": schema.name if schema else None, "encoding": channel.message_encoding,
                 "count": 0, "monotonic": True, "first_ns": message.log_time, "last_ns": message.log_time},
            )
            c["count"] += 1
            if message.log_time < c["last_ns"]:
                c["monotonic"] = False
            c["last_ns"] = message.log_time
            if c["count"] == 1:
                json.loads(message.data)  # the payload is JSON
            if schema is not None and schema.name == "foxglove.CompressedImage":
                import base64
                img = json.loads(message.data)
                jpeg = base64.b64decode(img["data"])
                c.setdefault("jpeg_ok", 0)
                c.setdefault("format", img.get("format"))
                c.setdefault("has_timestamp", "sec" in img.get("timestamp", {}) and "nsec" in img.get("timestamp", {}))
                # a JPEG: SOI at the start, EOI at the end, and a frame header
                if jpeg[:2] == b"\xff\xd8" and jpeg[-2:] == b"\xff\xd9" and (b"\xff\xc0" in jpeg or b"\xff\xc2" in jpeg):
                    c["jpeg_ok"] += 1
    except Exception as e:  # a truncated tail
        out["error"] = f"{type(e).__name__}: {e}"
with open(sys.argv[1], "rb") as f:
    try:
        for m in NonSeekingReader(f).iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
    except Exception:
        pass
# a finished file ends with a summary (statistics) and a footer
out["summary_message_count"] = None
with open(sys.argv[1], "rb") as f:
    try:
        from mcap.reader import SeekingReader
        summary = SeekingReader(f).get_summary()
        if summary is not None and summary.statistics is not None:
            out["summary_message_count"] = summary.statistics.message_count
    except Exception:
        pass
# how the chunks are compressed, as the file's records say
out["chunk_compression"] = []
with open(sys.argv[1], "rb") as f:
    try:
        from mcap.stream_reader import StreamReader
        from mcap.records import Chunk
        seen = set()
        for r in StreamReader(f, skip_magic=False, emit_chunks=True).records:
            if isinstance(r, Chunk):
                seen.add(r.compression)
        out["chunk_compression"] = sorted(seen)
    except Exception:
        pass
print(json.dumps(out))
