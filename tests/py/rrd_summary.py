#!/usr/bin/env python3
"""Summarise a Rerun .rrd with the PyPI rerun-sdk reader (independent of the crate that wrote
it): per entity path, the number of timed rows, the component names, the point count of every
Points3D row, and the timelines. Used by tests/tests/demo.rs.

Usage: rrd_summary.py FILE.rrd  ->  JSON on stdout.
"""
import json
import sys

import pyarrow as pa
import rerun as rr

reader = rr.chunk.RrdReader(sys.argv[1])
recordings = reader.recordings()
entities = {}
timelines = set()
for store in recordings:
    for chunk in reader.stream(store=store):
        rb = chunk.to_record_batch()
        e = entities.setdefault(chunk.entity_path, {"rows": 0, "static_rows": 0, "components": set(), "points": []})
        for i, field in enumerate(rb.schema):
            kind = (field.metadata or {}).get(b"rerun:kind", b"").decode()
            if kind == "index":
                timelines.add(field.name)
            elif kind == "data":
                e["components"].add(field.name)
                if field.name.endswith("positions") and not chunk.is_static:
                    col = rb.column(i)
                    for r in range(rb.num_rows):
                        cell = col[r].values
                        if cell is not None:
                            e["points"].append(len(cell))
        if chunk.is_static:
            e["static_rows"] += rb.num_rows
        else:
            e["rows"] += rb.num_rows
json.dump(
    {
        "reader": rr.__version__,
        "recordings": len(recordings),
        "blueprints": len(reader.blueprints()),
        "timelines": sorted(timelines),
        "entities": {k: {**v, "components": sorted(v["components"])} for k, v in entities.items()},
    },
    sys.stdout,
)
