"""Report on DIFF-IL runs: a Table-1-style markdown table (mean ± std over seeds, the paper's
numbers beside ours) and one learning-curve PNG per scenario.

    python recipes/report.py runs/diffil                       # every run under runs/diffil
    python recipes/report.py runs/multirun runs/diffil --out reports/sweep
    python recipes/report.py runs --scenarios cs-to-pend pend-to-cs --methods diffil --no-baselines

Writes ``<out>/report.md``, ``table.md``, ``summary.json`` and ``curves/<scenario>.png`` and
prints the table and which run directories went into each cell. Runs are grouped by the
scenario, method and budget (budget name and epochs planned) recorded in each
``metrics.json``: runs of different budgets are never averaged together. A run found twice
(same scenario, method, budget and seed) is counted once, with a warning saying which copy
is kept and why (see :mod:`torchrl_diffil.analysis.report` for what a cell is).
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without install


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("runs", nargs="*", default=["runs"], help="run directories, metrics.json files or trees "
                   "to search (default: runs)")
    p.add_argument("--out", default="reports", help="output directory (default: reports)")
    p.add_argument("--last", type=int, default=10, help="evaluation episodes averaged per run (default: 10)")
    p.add_argument("--scenarios", nargs="*", default=None, help="only these scenario ids")
    p.add_argument("--methods", nargs="*", default=None, help="only these methods")
    p.add_argument("--no-baselines", action="store_true", help="leave out the paper's D3IL/DeGAIL/GWIL/TPIL columns")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from torchrl_diffil.analysis.report import write_report

    summary = not_found = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            summary = write_report(a.runs, a.out, last=a.last, baselines=not a.no_baselines,
                                   scenarios=a.scenarios, methods=a.methods)
        except FileNotFoundError as err:  # no run under the given paths: a user's mistake
            not_found = err
    for w in caught:
        if issubclass(w.category, UserWarning):
            print(f"warning: {w.message}", file=sys.stderr)
    if not_found is not None:
        p.exit(2, f"error: {not_found}\n")
    print((Path(a.out) / "table.md").read_text())
    print("runs in each cell:\n" + summary["cells_text"] + "\n")
    print(f"{len(summary['runs'])} runs; report: {Path(a.out) / 'report.md'}; curves: "
          f"{', '.join(summary['curves'].values())}")
    return summary


if __name__ == "__main__":
    main()
