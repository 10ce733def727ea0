"""``python -m fusionlab.analysis {report,results} ...``."""
from .cli import main

raise SystemExit(main())
