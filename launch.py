#!/usr/bin/env python3
"""Entry point: `python launch.py run|add|kill|list|echo|hz|router|experiment|plot …`."""

import os

# One thread per process for the numerical libraries (docs/design.md §3), before numpy loads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
# more zenoh receive threads: a partition's lingering link closes must not stall routing (see
# hmpcc_launch/children.py)
os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 8))")

if __name__ == "__main__":
    import sys

    from hmpcc_launch.cli import main

    sys.exit(main())
