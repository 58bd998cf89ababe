"""`python -m search3d_rec.cli` runs the command line."""

from search3d_rec.cli import main

raise SystemExit(main())
