"""Throughput benchmark: the same as `llrr benchmark --json`.

    python benchmarks/run.py            # prints one JSON object

Measured after compilation, best of 5, one thread. See docs/benchmarks.md.
"""

import json

from llrr.benchmark import run_benchmark

if __name__ == "__main__":
    print(json.dumps(run_benchmark(), indent=1))
