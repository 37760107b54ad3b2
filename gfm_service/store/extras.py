"""Optional engines (PostgreSQL, S3, Ray) live in the ``scale`` extra; a setting that asks
for one without it installed fails at start-up with the command that fixes it, not with a
bare ``ModuleNotFoundError`` deep inside a request."""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["MissingExtra", "require"]


class MissingExtra(RuntimeError):
    """A setting selects an engine whose client library is not installed."""


def require(module: str, setting: str) -> ModuleType:
    """Import ``module`` or explain which setting needs it and how to install it."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        raise MissingExtra(f"{setting} needs the Python package {module!r}, which is not installed: "
                           "pip install -e '.[scale]' (psycopg, boto3, ray)") from e
