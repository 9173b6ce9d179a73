"""What a test module needs from the project's extras: skipped without it on a developer's
machine, a failure under CI (``CI=true``), which installs every extra the Quick start names."""

from __future__ import annotations

import importlib.util
import os

import pytest


def need(missing: list[str], what: str) -> None:
    """Skip ``what`` when something it needs is ``missing`` (descriptions with their install
    hint), except under CI (``CI=true``), where it is a failure: CI installs everything, so a
    skip there would hide a broken install. At a module's top it skips or fails the module."""
    if not missing:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true and {what} cannot run: missing {', '.join(missing)}",
                    pytrace=False)
    pytest.skip(f"missing {', '.join(missing)}", allow_module_level=True)


def need_modules(extra: str, *names: str) -> None:
    """:func:`need` for the Python modules ``names`` of the extra ``extra``
    (``pip install -e '.[extra]'``)."""
    need([f"{n} (pip install -e '.[{extra}]')" for n in names
          if importlib.util.find_spec(n) is None], f"{', '.join(names)}'s tests")
