#!/usr/bin/env python3
"""Pooled PD wakeup-latency percentiles from the `wakeup_series.json` of several doggy-rt runs
(report directories: every PD tick of a run shorter than 200 s is in its series, in ns).
Prints JSON {"samples", "p50_us", "p99_us", "p999_us", "max_us"}, with the same nearest-rank
percentiles as bench/cyclictest_hist.py."""

import json
import sys

samples = []
for path in sys.argv[1:]:
    with open(path) as f:
        samples.extend(json.load(f)["pd"])
samples.sort()


def pct(q):
    if not samples:
        return 0.0
    i = min(len(samples) - 1, max(0, int(q * len(samples) + 0.999999) - 1))
    return round(samples[i] / 1000.0, 1)


print(json.dumps({
    "samples": len(samples),
    "p50_us": pct(0.5),
    "p99_us": pct(0.99),
    "p999_us": pct(0.999),
    "max_us": round(samples[-1] / 1000.0, 1) if samples else 0.0,
}))
