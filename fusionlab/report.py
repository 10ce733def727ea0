"""``python -m fusionlab.report SWEEP_DIR`` = ``python -m fusionlab.analysis report SWEEP_DIR``,
kept because DESIGN.md lists it among the commands users type."""
import sys

from .analysis.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["report", *sys.argv[1:]]))
