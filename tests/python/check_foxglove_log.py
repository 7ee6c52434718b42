"""Checks an episode's Foxglove messages against Foxglove's PUBLISHED schemas, as a user's tools
would read them.

Usage: check_foxglove_log.py SCHEMAS_TGZ LOG [LOG ...]

SCHEMAS_TGZ is the `@foxglove/schemas` npm package as `npm pack` fetched it; its
`dist/jsonschema/index.js` holds each schema as a JSON object literal (`exports.Name = {...};`).
Each LOG is read with the stock Python `mcap` reader (chunk CRCs checked). For every channel whose
schema is named `foxglove.*`: the schema encoding must be `jsonschema`, the message encoding
`json`, the schema text the log declares must equal the published one, and every message must
validate against the published schema (`jsonschema`, draft 2020-12); a CompressedImage's data
must be base64 of a whole JPEG (SOI … EOI). Log times must not go back within a channel.

Prints one JSON line per log: per topic its schema and message count, the first log time, the
messages' bytes (Foxglove's and the others', uncompressed), the file's size and the log's
`episode` metadata. Exits 1 with the first fault found.
"""

import base64
import json
import os
import sys
import tarfile
from collections import defaultdict

import jsonschema
from mcap.reader import make_reader


def published_schemas(tgz: str) -> dict:
    with tarfile.open(tgz) as tar:
        member = tar.extractfile("package/dist/jsonschema/index.js")
        if member is None:
            raise SystemExit(f"{tgz}: no dist/jsonschema/index.js")
        text = member.read().decode()
    decoder = json.JSONDecoder()
    schemas = {}
    marker = "\nexports."
    at = text.find(marker)
    while at >= 0:
        name_end = text.find(" = ", at)
        name = text[at + len(marker) : name_end]
        start = name_end + 3
        if text.startswith("{", start):
            schema, end = decoder.raw_decode(text, start)
            schemas[schema["title"]] = schema
            at = text.find(marker, end)
        else:
            at = text.find(marker, start)
    if not schemas:
        raise SystemExit(f"{tgz}: no schema found")
    return schemas


def fail(log: str, detail: str) -> None:
    print(f"{log}: {detail}", file=sys.stderr)
    sys.exit(1)


def check_image(log: str, topic: str, message: dict) -> None:
    jpeg = base64.b64decode(message["data"], validate=True)
    if message["format"] != "jpeg" or not (
        jpeg.startswith(b"\xff\xd8") and jpeg.endswith(b"\xff\xd9")
    ):
        fail(log, f"{topic}: not a whole JPEG ({message['format']}, {len(jpeg)} bytes)")


def check_log(log: str, published: dict) -> dict:
    topics = {}
    counts = defaultdict(int)
    last_time = {}
    first_time = None
    metadata = {}
    validators = {}
    sizes = defaultdict(int)
    with open(log, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for record in reader.iter_metadata():
            metadata[record.name] = dict(record.metadata)
        for schema, channel, message in reader.iter_messages():
            if first_time is None or message.log_time < first_time:
                first_time = message.log_time
            family = "foxglove" if schema.name.startswith("foxglove.") else "other"
            sizes[family] += len(message.data)
            if family != "foxglove":
                continue
            topic = channel.topic
            if schema.encoding != "jsonschema" or channel.message_encoding != "json":
                fail(log, f"{topic}: encodings {schema.encoding}/{channel.message_encoding}")
            if schema.name not in published:
                fail(log, f"{topic}: {schema.name} is not a published Foxglove schema")
            if schema.name not in validators:
                if json.loads(schema.data) != published[schema.name]:
                    fail(log, f"{topic}: the declared {schema.name} differs from the published one")
                validators[schema.name] = jsonschema.Draft202012Validator(published[schema.name])
            value = json.loads(message.data)
            errors = sorted(validators[schema.name].iter_errors(value), key=str)
            if errors:
                fail(log, f"{topic} at {message.log_time}: {errors[0].message} ({value})"[:2000])
            if schema.name == "foxglove.CompressedImage":
                check_image(log, topic, value)
            if message.log_time < last_time.get(topic, 0):
                fail(log, f"{topic}: log time goes back at {message.log_time}")
            last_time[topic] = message.log_time
            topics[topic] = schema.name
            counts[topic] += 1
    return {
        "log": log,
        "topics": {t: [topics[t], counts[t]] for t in sorted(topics)},
        "messages": sum(counts.values()),
        "first_log_time_ns": first_time,
        "message_bytes": dict(sizes),
        "file_bytes": os.path.getsize(log),
        "metadata": metadata,
    }


def main() -> int:
    published = published_schemas(sys.argv[1])
    for log in sys.argv[2:]:
        print(json.dumps(check_log(log, published)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
