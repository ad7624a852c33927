"""Table I: print the table written by ``adjointdoc paper``.

Usage: python paper_figures/table1.py [OUT_DIR]
"""

import csv
import sys
from pathlib import Path

out = Path(sys.argv[1] if len(sys.argv) > 1 else "paper_output")
with open(out / "table1.csv") as f:
    rows = list(csv.DictReader(f))
print(f"{'case':<16} {'P_t':>8} {'MC':>8} {'+-':>7} {'paper':>7} {'s':>7}")
for r in rows:
    print(f"{r['case']:<16} {float(r['P_t']):8.4f} {float(r['P_t_monte_carlo']):8.4f} "
          f"{float(r['P_t_monte_carlo_stderr']):7.4f} {r['paper_P_t']:>7} "
          f"{float(r['seconds']):7.1f}")
