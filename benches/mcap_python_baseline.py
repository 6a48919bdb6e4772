#!/usr/bin/env python3
"""Python baseline for benches/episode.rs: decode every message of FILE with mcap-ros2-support.

Usage: mcap_python_baseline.py FILE.mcap [REFERENCE_TOPIC]
Prints MB/s of file and steps/s (messages on the reference topic, default the front colour image).
"""
import os
import sys
import time

from mcap_ros2.reader import read_ros2_messages


def main() -> None:
    path = sys.argv[1]
    ref = sys.argv[2] if len(sys.argv) > 2 else "/front/color/image_raw"
    size = os.path.getsize(path)
    t = time.perf_counter()
    n = steps = 0
    for m in read_ros2_messages(path, log_time_order=False):
        n += 1
        if m.channel.topic == ref:
            steps += 1
    dt = time.perf_counter() - t
    print(f"python mcap-ros2-support: {size / 1e6 / dt:.0f} MB/s of file, {steps / dt:.1f} steps/s, "
          f"{n} messages, {dt:.2f} s")


if __name__ == "__main__":
    main()
