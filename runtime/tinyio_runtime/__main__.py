"""``python -m tinyio_runtime MODEL --input FILE --out traj.csv`` (same as ``tinyio-reckon``)."""

from .cli import main

raise SystemExit(main())
