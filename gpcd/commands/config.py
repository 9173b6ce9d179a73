"""``gpcd config list [--json]`` and ``gpcd config show NAME``: the packaged configs.

The example configs ship as the package data ``gpcd.configs`` (``config/*.yaml`` in the source),
so a user without a checkout can start from one: ``gpcd config show rig > rig.yaml``.
"""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from importlib.abc import Traversable

from gpcd.cli import print_json
from gpcd.config import DEFAULT_CONFIG
from gpcd.errors import EXIT_OK, UsageError

SUMMARY_CHARS = 60
"""At most this many characters of a config's first comment line in ``gpcd config list``."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("config", help="list the packaged configs, print one (a start for your "
                       "own)", description="The example configs packaged with gpcd.")
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    q = actions.add_parser("list", help="the packaged configs, each with its first comment line")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=list_configs)
    q = actions.add_parser("show", help="print a packaged config (gpcd config show rig > rig.yaml)")
    q.add_argument("name", metavar="NAME", help="as listed, with or without .yaml")
    q.set_defaults(func=show)


def packaged() -> dict[str, Traversable]:
    """Name (without ``.yaml``) → the packaged file, sorted by name."""
    files = {f.name.removesuffix(".yaml"): f for f in resources.files("gpcd.configs").iterdir()
             if f.is_file() and f.name.endswith(".yaml")}
    return dict(sorted(files.items()))


def summary(text: str) -> str:
    """The first comment line of a config, cut to :data:`SUMMARY_CHARS`."""
    for line in text.splitlines():
        if line.startswith("#"):
            line = line.lstrip("#").strip()
            return line if len(line) <= SUMMARY_CHARS else line[:SUMMARY_CHARS - 3] + "..."
        if line.strip():
            break
    return ""


def list_configs(args: argparse.Namespace) -> int:
    """Each packaged config: its name, its first comment line; the default (no ``--config``)
    marked."""
    found = {name: summary(f.read_text("utf-8")) for name, f in packaged().items()}
    default = DEFAULT_CONFIG.removesuffix(".yaml")
    if args.json:
        print_json([{"name": name, "summary": text, "default": name == default}
                    for name, text in found.items()])
        return EXIT_OK
    width = max((len(name) for name in found), default=0)
    for name, text in found.items():
        mark = " (the default)" if name == default else ""
        print(f"{name:<{width}}  {text}{mark}".rstrip())
    return EXIT_OK


def show(args: argparse.Namespace) -> int:
    """Print one packaged config as it is shipped, comments and all."""
    configs = packaged()
    name = args.name.removesuffix(".yaml")
    if name not in configs:
        raise UsageError(f"no packaged config {args.name!r}; one of {', '.join(configs)}")
    sys.stdout.write(configs[name].read_text("utf-8"))
    return EXIT_OK
