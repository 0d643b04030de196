#!/usr/bin/env python3
"""Percentiles from `cyclictest -q -h N` output on stdin (one thread): prints JSON
{"samples", "p50_us", "p99_us", "p999_us", "max_us", "overflows"}. Buckets are 1 µs; samples
beyond the histogram count as overflows and as the reported max. Several runs' outputs
concatenated (scripts/bench.sh measures the floor before, between and after its stack runs)
are pooled: counts and overflows add up, the max is the largest."""

import json
import sys

counts = {}
overflow = 0
max_us = 0
for line in sys.stdin:
    parts = line.split()
    if not parts:
        continue
    if line.startswith("# Histogram Overflows"):
        overflow += int(parts[-1])
    elif line.startswith("# Max Latencies"):
        max_us = max(max_us, int(parts[-1]))
    elif not line.startswith("#") and len(parts) >= 2 and parts[0].isdigit():
        counts[int(parts[0])] = counts.get(int(parts[0]), 0) + int(parts[1])
total = sum(counts.values()) + overflow


def pct(q):
    need = q * total
    seen = 0
    for us in sorted(counts):
        seen += counts[us]
        if seen >= need:
            return us
    return max_us


print(json.dumps({"samples": total, "p50_us": pct(0.5), "p99_us": pct(0.99), "p999_us": pct(0.999),
                  "max_us": max_us, "overflows": overflow}))
