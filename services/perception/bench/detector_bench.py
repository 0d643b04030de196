#!/usr/bin/env python3
"""The perception detector's steps in Python OpenCV, timed per frame.

Usage: detector_bench.py DIR [--iters N]

DIR holds bgr.npy (N, 480, 640, 3) uint8, depth.npy (N, 480, 640) uint16 (mm) and
optionally windows.npy (N, 4) int32 (x, y, width, height searched per frame), as
written by `cargo run --release -p doggy-perception --example detector_bench`, which runs
this script and prints the Rust/Python ratio. The steps match
doggy_perception::detector::Detector::detect on the whole frame: BGR->HSV, inRange with the
paper's green, findContours (external, no approximation), the biggest contour with at least
10 points and an area in [10, 40000] px^2, the filled contour over its bounding box, its
centroid, and the median of the nearer half of the valid depths (0.1-8 m) inside it.
Needs: pip install opencv-python-headless numpy
"""

import argparse
import os
import time

import cv2
import numpy as np

LO = np.array([35, 60, 60], dtype=np.uint8)
HI = np.array([82, 255, 255], dtype=np.uint8)
MIN_POINTS = 10
MIN_AREA = 10.0
MAX_AREA = 40000.0
MAX_CONTOURS = 256
DEPTH_LO, DEPTH_HI = 100, 8000  # mm


def detect(bgr, depth, win=None):
    if win is not None:
        # The same window the Rust pipeline searched: numpy views, no copy.
        wx, wy, ww, wh = (int(v) for v in win)
        bgr = bgr[wy:wy + wh, wx:wx + ww]
        depth = depth[wy:wy + wh, wx:wx + ww]
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, LO, HI)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours or len(contours) > MAX_CONTOURS:
        return None
    best, best_area = None, -1.0
    for c in contours:
        if len(c) < MIN_POINTS:
            continue
        area = cv2.contourArea(c)
        if area < MIN_AREA or area > MAX_AREA or area <= best_area:
            continue
        best, best_area = c, area
    if best is None:
        return None
    x, y, w, h = cv2.boundingRect(best)
    fill = np.zeros((h, w), dtype=np.uint8)
    cv2.drawContours(fill, [best], 0, 255, cv2.FILLED, offset=(-x, -y))
    m = cv2.moments(fill, True)
    if m["m00"] <= 0:
        return None
    u = m["m10"] / m["m00"] + x
    v = m["m01"] / m["m00"] + y
    d = depth[y:y + h, x:x + w][fill != 0]
    d = d[(d >= DEPTH_LO) & (d <= DEPTH_HI)]
    if d.size == 0:
        return (u, v, None)
    half = (d.size + 1) // 2
    near = np.partition(d, half - 1)[:half]
    k = (half - 1) // 2
    return (u, v, int(np.partition(near, k)[k]))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    cv2.setNumThreads(a.threads)
    bgr = np.load(os.path.join(a.dir, "bgr.npy"))
    depth = np.load(os.path.join(a.dir, "depth.npy"))
    n = bgr.shape[0]
    wpath = os.path.join(a.dir, "windows.npy")
    windows = np.load(wpath) if os.path.exists(wpath) else None
    modes = [("full", None)] + ([("window", windows)] if windows is not None else [])
    for mode, wins in modes:
        for i in range(min(5, n)):
            detect(bgr[i], depth[i])
        times = []
        found = 0
        for _ in range(a.iters):
            for i in range(n):
                f, d = bgr[i], depth[i]
                w = None if wins is None else wins[i]
                t = time.perf_counter_ns()
                r = detect(f, d, w)
                times.append((time.perf_counter_ns() - t) / 1e6)
                found += r is not None
        times.sort()
        p = lambda q: times[round((len(times) - 1) * q)]
        print(
            f"python opencv {cv2.__version__}, {mode:6}: p50 {p(0.5):.3f} ms  "
            f"p99 {p(0.99):.3f} ms  max {times[-1]:.3f} ms  ({found}/{len(times)} detected)"
        )
        print(f"RESULT {mode} p50_ms={p(0.5):.4f} p99_ms={p(0.99):.4f} frames={len(times)}")


if __name__ == "__main__":
    main()
