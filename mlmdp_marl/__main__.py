"""``python -m mlmdp_marl``: the ``mlmdp-marl`` command (:mod:`mlmdp_marl.console`)."""

from mlmdp_marl.console import main

raise SystemExit(main())
