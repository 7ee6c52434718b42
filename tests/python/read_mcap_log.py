"""Reads an episode's log.mcap with the stock Python `mcap` reader, as a user would.

Usage: read_mcap_log.py LOG

`make_reader(...).iter_messages()` must read the log to its end without an exception: a log
the recorder finished, and also one whose recorder was killed (the rig keeps a provisional
footer after every chunk it hands to the operating system). Prints one JSON line: the messages
per topic, the frame-sets, and whether the file has a summary section.
"""

import json
import sys
from collections import Counter

from mcap.reader import make_reader


def main() -> int:
    path = sys.argv[1]
    topics = Counter()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for _schema, channel, _message in reader.iter_messages():
            topics[channel.topic] += 1
    print(
        json.dumps(
            {
                "messages": sum(topics.values()),
                "frame_sets": topics.get("/rig/frameset", 0),
                "topics": dict(topics),
                "summary": summary is not None,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
