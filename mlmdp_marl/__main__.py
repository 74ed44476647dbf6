"""``python -m mlmdp_marl``: the ``mlmdp-marl`` command (:mod:`mlmdp_marl.console`)."""

from __future__ import annotations

from mlmdp_marl.console import main

if __name__ == "__main__":
    raise SystemExit(main())
