"""Write transactions per second through the database's one write lock (issue 11's capacity
model): every running job writes its progress and renews its lease in one short write
transaction (``services.jobs.report_progress``), and every write holds the engine's write lock
(SQLite ``BEGIN IMMEDIATE``, PostgreSQL a transaction advisory lock), so this rate bounds how
many jobs a deployment can run at one progress write each ``GFM_PROGRESS_EVERY_S``.

``--writers`` threads each own one running job and write its progress as fast as they can
for ``--seconds``, on SQLite (a file in a temp dir) and on a real PostgreSQL (Debian package,
started here on loopback, fsync off: the lock's cost, not the disk's). Writes
``benchmarks/results/db_writes.json``.

    python benchmarks/db_writes.py [--seconds 5] [--writers 1 4 16] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "tests"))  # after the packages: tests/adaptation is a test dir

from engines import PostgresServer  # noqa: E402
from gfm_service.services import jobs as job_states  # noqa: E402
from gfm_service.store import Database  # noqa: E402
from gfm_service.store.postgres_db import PostgresDatabase  # noqa: E402
from gfm_service.store.repositories import CameraRepository, JobRepository  # noqa: E402
from gfm_service.store.sqlite_db import SQLiteDatabase  # noqa: E402

TERMS = {"total": 0.1, "photometric": 0.08, "homography": 0.01, "normal": 0.01, "valid_fraction": 0.9}


def running_jobs(db: Database, n: int) -> list[tuple[int, str]]:
    """``n`` claimed jobs (one camera each), as (job id, run token)."""
    now = time.time()
    with db.transaction() as conn:
        for k in range(n):
            CameraRepository(db).put(conn, f"bench-{k}", {"bench": True}, now)
            JobRepository(db).insert(conn, f"bench-{k}", {"source": "bench"}, 100, None, now)
    claimed = [job_states.claim_next(db, lease_s=600.0) for _ in range(n)]
    assert all(c is not None for c in claimed)
    return claimed  # type: ignore[return-value]


def write_rate(db: Database, writers: int, seconds: float) -> float:
    """Progress writes per second with ``writers`` threads, each on its own job."""
    jobs = running_jobs(db, writers)
    counts = [0] * writers
    stop = time.monotonic() + seconds

    def writer(i: int) -> None:
        job_id, token = jobs[i]
        while time.monotonic() < stop:
            assert job_states.report_progress(db, job_id, token, counts[i], TERMS, 1.0, 10.0)
            counts[i] += 1
        db.close()

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(writers)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(counts) / (time.monotonic() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--writers", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "db_writes.json")
    args = p.parse_args()
    pg = PostgresServer().start()
    work = Path(tempfile.mkdtemp(prefix="gfm-db-writes-"))
    results: dict[str, object] = {"seconds": args.seconds, "repeats": args.repeats, "engines": {}}
    try:
        engines = {"sqlite": lambda k: SQLiteDatabase(work / f"w{k}.sqlite3"),
                   "postgresql": lambda k: PostgresDatabase(pg.create_database())}
        for name, make in engines.items():
            rows = []
            for writers in args.writers:
                rates = [write_rate(make(f"{writers}-{r}"), writers, args.seconds) for r in range(args.repeats)]
                rows.append({"writers": writers, "writes_per_s": [round(x, 1) for x in rates],
                             "median": round(statistics.median(rates), 1)})
                print(name, rows[-1], flush=True)
            results["engines"][name] = rows
    finally:
        pg.stop()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
