"""``python -m wire.router --listen tcp/127.0.0.1:7447 [--config deploy/router.json5]``."""

from __future__ import annotations

import argparse
import sys

from .lifecycle import watch_parent
from .zenoh_bus import DEFAULT_ENDPOINT, run_router


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m wire.router", description="Run a Shoal zenoh router.")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT, help="endpoint to listen on (default %(default)s)")
    p.add_argument("--config", default=None, help="router json5 config (default deploy/router.json5)")
    a = p.parse_args(argv)
    watch_parent()  # SIGTERM to itself when the parent dies; run_router handles it
    return run_router(a.listen, a.config)


if __name__ == "__main__":
    sys.exit(main())
