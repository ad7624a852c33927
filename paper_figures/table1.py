"""Table I: print the table written by ``adjointdoc paper``.

Usage: python paper_figures/table1.py [OUT_DIR]

Columns: P_t of the density under the distinct-sensor coverage and the paper's piece
sum, the flow-path Monte Carlo (with its standard error), the agents' Monte Carlo,
the paper's value and the row's time.
"""

import csv
import sys
from pathlib import Path

out = Path(sys.argv[1] if len(sys.argv) > 1 else "paper_output")
with open(out / "table1.csv") as f:
    rows = list(csv.DictReader(f))
print(f"{'start':<7} {'case':<20} {'distinct':>8} {'pieces':>8} {'flow':>8} {'+-':>7} "
      f"{'iid':>7} {'strat':>7} {'paper':>7} {'s':>7}")
for r in rows:
    print(f"{r['start']:<7} {r['case']:<20} {float(r['P_t']):8.4f} "
          f"{float(r['P_t_piece_sum']):8.4f} {float(r['P_t_flow_path']):8.4f} "
          f"{float(r['P_t_flow_path_stderr']):7.4f} {float(r['P_t_monte_carlo']):7.4f} "
          f"{float(r['P_t_monte_carlo_stratified']):7.4f} {r['paper_P_t']:>7} "
          f"{float(r['seconds']):7.1f}")
