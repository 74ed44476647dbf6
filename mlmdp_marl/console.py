"""The ``mlmdp-marl`` command's entry point: the CLI, or one line when it cannot load.

The CLI lives in :mod:`mlmdp_marl.experiments.cli`; importing the experiment layer checks that
the top-level package ``envs`` is mlmdp-marl's (an unrelated PyPI package has that name). When
it is not, the command prints that check's message, which names the fix, as one line and exits
with status 2, instead of an import traceback.
"""

from __future__ import annotations

import sys

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run ``mlmdp-marl`` with ``argv`` (default: the command line); return its exit status."""
    try:
        from mlmdp_marl.experiments.cli import main as cli_main
    except ImportError as error:
        if "pip uninstall envs" not in str(error):
            raise
        print(f"mlmdp-marl: error: {error}", file=sys.stderr)
        return 2
    return cli_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
