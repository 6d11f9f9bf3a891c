"""Reads MCAP files with Foxglove's own Python reader (PyPI `mcap`), as a user's script would:
`make_reader` on the open file (its seeking reader, which falls back to reading from the start
when a file has no summary). Prints one JSON line per file: the messages read, the last log
time, whether the file has a summary and the message count its statistics give.

Usage: python mcap_read.py FILE..."""

import json
import sys

from mcap.reader import make_reader

for path in sys.argv[1:]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        count, last = 0, 0
        for _schema, _channel, message in reader.iter_messages():
            count += 1
            last = max(last, message.log_time)
        stats = summary.statistics.message_count if summary and summary.statistics else None
        print(json.dumps({"path": path, "messages": count, "last_log_time": last,
                          "summary": summary is not None, "statistics_count": stats}))
