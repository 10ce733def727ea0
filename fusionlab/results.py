"""``python -m fusionlab.results ...`` = ``python -m fusionlab.analysis results ...``, kept because
earlier docs/results.md files print it as their regenerate command."""
import sys

from .analysis.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["results", *sys.argv[1:]]))
