#!/usr/bin/env python3
"""Step time of a doggy-rt policy model in onnxruntime (CPU, one thread, batch 1).

Feeds the same kind of input the Rust benchmark does (a fixed pseudo-random observation,
state tensors carried from step to step) and prints one JSON line:
{"p50_us": .., "p99_us": .., "steps": .., "onnxruntime": "1.x"}.

Usage: python3 policies/bench_onnxruntime.py MODEL.onnx [STEPS]
Needs: pip install onnxruntime numpy
"""

import json
import sys
import time

import numpy as np
import onnxruntime as ort


def main():
    path = sys.argv[1]
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 5000
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    feeds = {}
    for i in sess.get_inputs():
        shape = [d if isinstance(d, int) else 1 for d in i.shape]
        feeds[i.name] = (
            (0.3 * rng.standard_normal(shape)).astype(np.float32)
            if i.name == "obs"
            else np.zeros(shape, np.float32)
        )
    outputs = [o.name for o in sess.get_outputs()]
    # State outputs feed the inputs of the same name with _in for _out.
    pairs = [(o, o.replace("_out", "_in")) for o in outputs if o.endswith("_out")]
    times = []
    for k in range(steps + 200):
        t = time.perf_counter_ns()
        res = sess.run(outputs, feeds)
        dt = time.perf_counter_ns() - t
        for (o, i) in pairs:
            feeds[i] = res[outputs.index(o)]
        if k >= 200:
            times.append(dt / 1e3)
    times.sort()
    pct = lambda p: times[round((len(times) - 1) * p)]
    print(
        json.dumps(
            {
                "p50_us": pct(0.5),
                "p99_us": pct(0.99),
                "steps": steps,
                "onnxruntime": ort.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
