"""Entry point: ``python -m tactile_iht.analysis --manifest runs.yaml --out DIR``."""
import sys

from .cli import main

sys.exit(main())
