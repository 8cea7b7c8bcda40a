"""`python -m parkpilot ...` is the `parkpilot` console script (torchrun launches training this way)."""
from parkpilot.cli import main

raise SystemExit(main())
