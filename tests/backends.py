"""The two storage backends the service tests run against, as one parameter:
``sqlite`` (the embedded default: SQLite + local blobs) and ``postgres-s3`` (PostgreSQL +
S3-compatible objects, on the real engines of :mod:`engines`).

``Backend.overrides(data_dir)`` gives the settings for one app's store: nothing for
``sqlite``; for ``postgres-s3`` a fresh database and a fresh bucket prefix, the same ones
again for the same data dir (a restarted app finds its data).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from engines import MotoServer, PostgresServer

__all__ = ["BACKENDS", "BOTH", "Backend"]

BACKENDS = ("sqlite", "postgres-s3")

BOTH = pytest.mark.parametrize("backend", BACKENDS, indirect=True)
"""Run a test on both backends in the default run too (the store's own tests: the store is
what differs between them)."""


@dataclass
class Backend:
    name: str
    pg: PostgresServer | None = None
    s3: MotoServer | None = None
    _stores: dict[Path, dict[str, object]] = field(default_factory=dict)

    def overrides(self, data_dir: Path) -> dict[str, object]:
        if self.pg is None or self.s3 is None:
            return {}
        key = Path(data_dir).resolve()
        if key not in self._stores:
            self._stores[key] = {"database_url": self.pg.create_database(), "blob_url": self.s3.blob_url(),
                                 "s3_endpoint_url": self.s3.endpoint, "s3_region": "us-east-1"}
        return self._stores[key]
