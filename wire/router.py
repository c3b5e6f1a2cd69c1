"""``python -m wire.router --listen tcp/127.0.0.1:7447 [--listen ENDPOINT ...] [--config deploy/router.json5]``."""

from __future__ import annotations

import argparse
import sys

from .lifecycle import watch_parent
from .zenoh_bus import DEFAULT_ENDPOINT, run_router


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m wire.router", description="Run a Shoal zenoh router.")
    p.add_argument("--listen", action="append", default=None,
                   help=f"endpoint to listen on, repeatable (default {DEFAULT_ENDPOINT})")
    p.add_argument("--config", default=None, help="router json5 config (default deploy/router.json5)")
    a = p.parse_args(argv)
    watch_parent()  # SIGTERM to itself when the parent dies; run_router handles it
    return run_router(a.listen or DEFAULT_ENDPOINT, a.config)


if __name__ == "__main__":
    sys.exit(main())
