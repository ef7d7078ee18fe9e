#!/usr/bin/env python3
"""`detect` throughput, whole process: the median of 10 runs on a log, for each binary given.

    target/release/ugv-fdi scenario circle-fault --duration 2000 --log --out /tmp/perf
    python3 benches/detect_throughput.py /tmp/perf/log/circle-fault.csv OLD_BINARY target/release/ugv-fdi

A CSV log is also converted to NDJSON beside it, and both are timed.
"""
import subprocess
import sys
import time


def ndjson_of(csv_path):
    out = csv_path.rsplit(".", 1)[0] + ".ndjson"
    with open(csv_path) as f, open(out, "w") as o:
        next(f)
        for line in f:
            v = line.strip().split(",")
            o.write('{"t":%s,"y":[%s,%s,%s,%s],"tau":[%s,%s,%s,%s]}\n' % tuple(v))
    return out


def median_run(binary, log, runs=10):
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run([binary, "detect", "--input", log, "--friction", "1.2"],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2]


def main():
    log, binaries = sys.argv[1], sys.argv[2:]
    samples = sum(1 for _ in open(log)) - 1
    for path in [log, ndjson_of(log)]:
        for b in binaries:
            t = median_run(b, path)
            print(f"{path.rsplit('.', 1)[1]:6} {b}: median {t * 1e3:.1f} ms, {samples / t / 1e6:.2f} M samples/s")


if __name__ == "__main__":
    main()
