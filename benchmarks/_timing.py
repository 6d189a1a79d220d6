"""Timing helper shared by the benchmarks: compare variants under the same machine drift."""
from __future__ import annotations

import time
from collections.abc import Callable


def interleaved_rates(runs: dict[str, Callable[[int], None]], steps: int, block: int) -> dict[str, float]:
    """Items/s of each ``run(n)`` (which does ``n`` items), measured in alternating blocks.

    This machine is a shared VM whose speed drifts over minutes (docs/measurements.md): timing the
    variants one after another measures the drift as much as the variants. Alternating
    blocks of ``block`` items exposes all of them to the same drift.
    """
    elapsed = dict.fromkeys(runs, 0.0)
    done = 0
    while done < steps:
        n = min(block, steps - done)
        for name, run in runs.items():
            t0 = time.perf_counter()
            run(n)
            elapsed[name] += time.perf_counter() - t0
        done += n
    return {name: steps / t for name, t in elapsed.items()}
