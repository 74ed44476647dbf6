"""``python -m mlmdp_marl``: the same command line as ``mlmdp-marl``."""

from __future__ import annotations

from mlmdp_marl.experiments.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
