"""Hostile input against a real ``gfm serve`` (uvicorn, loopback, auth from token files):
chunked bodies answered before they are read, a 500 that keeps the keep-alive connection,
liveness under inference load, two servers on one data dir, and a bounded schemathesis run
with 0 responses >= 500.
"""

from __future__ import annotations

import http.client
import re
import select
import shutil
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from live_server import LiveServer
from service_support import png, zip_bytes

pytestmark = pytest.mark.slow

INFER, ADMIN = "infer-live-token-1", "admin-live-token-1"
AUTH = {"Authorization": f"Bearer {ADMIN}"}


@pytest.fixture(scope="module")
def server(tmp_path_factory, synthetic_clip):
    root = tmp_path_factory.mktemp("live")
    (root / "admin.tokens").write_text(f"# admin tokens\n{ADMIN}\n")
    srv = LiveServer(root / "data", env={"GFM_INFER_TOKEN_FILE": str(root / "infer.tokens"),
                                         "GFM_MAX_JSON_BYTES": str(64 * 1024), "GFM_MAX_UPLOAD_BYTES": "2000000",
                                         "GFM_MAX_QUEUE_LENGTH": "2"},
                     args=["--admin-token-file", str(root / "admin.tokens")])
    (root / "infer.tokens").write_text(f"{INFER}\n")
    srv.start()
    r = httpx.put(srv.url + "/v1/cameras/cam", json=synthetic_clip.camera_body(), headers=AUTH)
    assert r.status_code == 201, r.text
    yield srv
    srv.stop()


def _raw(port: int, head: str, body_chunks, max_send: int, timeout: float = 20.0) -> tuple[int, int, float]:  # noqa: ANN001
    """Send ``head`` then chunked ``body_chunks`` until the server answers (or ``max_send``
    bytes); returns (status, body bytes sent, seconds to the answer)."""
    start = time.monotonic()
    sent = 0
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(head.encode())
        for chunk in body_chunks:
            if select.select([s], [], [], 0)[0] or sent >= max_send:
                break
            try:
                s.sendall(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
            except (BrokenPipeError, ConnectionResetError):
                break
            sent += len(chunk)
        select.select([s], [], [], max(0.0, timeout - (time.monotonic() - start)))
        data = b""
        try:
            while b"\r\n" not in data:
                part = s.recv(4096)
                if not part:
                    break
                data += part
        except (ConnectionResetError, TimeoutError, socket.timeout):
            pass
    m = re.match(rb"HTTP/1\.[01] (\d{3})", data)
    return (int(m.group(1)) if m else 0), sent, time.monotonic() - start


def _chunks(n: int, size: int = 64 * 1024):  # noqa: ANN202
    for _ in range(n):
        yield b"x" * size


def test_tokens_come_from_files(server):
    assert httpx.get(server.url + "/v1/cameras", headers={"Authorization": f"Bearer {INFER}"}).status_code == 200
    assert httpx.get(server.url + "/v1/cameras").status_code == 401


def test_chunked_body_without_a_token_is_401_before_any_body_byte(server):
    head = ("PUT /v1/cameras/x HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            "Transfer-Encoding: chunked\r\n\r\n")
    status, sent, seconds = _raw(server.port, head, iter(()), max_send=0, timeout=10.0)
    assert status == 401 and sent == 0 and seconds < 5.0
    head = ("POST /v1/infer HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: multipart/form-data; boundary=zz\r\n"
            "Transfer-Encoding: chunked\r\n\r\n")
    status, sent, _ = _raw(server.port, head, iter(()), max_send=0, timeout=10.0)
    assert status == 401 and sent == 0


def test_chunked_json_over_the_limit_is_cut_off_with_413(server):
    rss_before = server.rss_mb()
    head = ("PUT /v1/cameras/x HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            f"Authorization: Bearer {ADMIN}\r\nTransfer-Encoding: chunked\r\n\r\n")
    status, sent, _ = _raw(server.port, head, _chunks(4096), max_send=256 << 20)  # would be 256 MiB
    assert status == 413
    assert sent < 16 << 20, f"{sent} bytes were accepted before the 413"
    assert server.rss_mb() - rss_before < 100


def test_chunked_upload_over_the_limit_is_cut_off_with_413(server):
    head = ("POST /v1/cameras/cam/frames HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            "Content-Type: multipart/form-data; boundary=zz\r\n"
            f"Authorization: Bearer {ADMIN}\r\nTransfer-Encoding: chunked\r\n\r\n")
    first = b'--zz\r\nContent-Disposition: form-data; name="image"; filename="f.png"\r\n\r\n'
    tmp_before = len(list(Path("/tmp").glob("*")))

    def body():  # noqa: ANN202
        yield first
        yield from _chunks(4096)

    status, sent, _ = _raw(server.port, head, body(), max_send=256 << 20)
    assert status == 413 and sent < 16 << 20
    assert len(list(Path("/tmp").glob("*"))) <= tmp_before + 1


def test_a_500_is_json_with_a_request_id_and_keeps_the_connection(server, synthetic_clip):
    import sqlite3

    db = sqlite3.connect(server.data_dir / "gfm.sqlite3", timeout=30)
    with db:  # a storage fault for one camera only, injected in the database itself
        db.execute("CREATE TRIGGER IF NOT EXISTS boom BEFORE INSERT ON stream_frames WHEN NEW.camera_id = 'boom' "
                   "BEGIN SELECT RAISE(ABORT, 'injected fault'); END")
    db.close()
    assert httpx.put(server.url + "/v1/cameras/boom", json=synthetic_clip.camera_body(), headers=AUTH).status_code == 201
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    boundary = "b0undary"
    body = (f'--{boundary}\r\nContent-Disposition: form-data; name="image"; filename="f.png"\r\n'
            "Content-Type: image/png\r\n\r\n").encode() + png(synthetic_clip.images[0]) + f"\r\n--{boundary}--\r\n".encode()
    conn.request("POST", "/v1/cameras/boom/frames", body=body,
                 headers={**AUTH, "Content-Type": f"multipart/form-data; boundary={boundary}"})
    r = conn.getresponse()
    text = r.read().decode()
    assert r.status == 500, text
    rid = r.getheader("x-request-id")
    assert rid and rid in text and "injected" not in text and str(server.data_dir) not in text
    sock = conn.sock
    for _ in range(20):  # the same keep-alive connection serves the next requests
        conn.request("GET", "/healthz")
        r2 = conn.getresponse()
        assert r2.status == 200 and r2.read()
        assert conn.sock is sock
    conn.close()
    assert rid in server.log()  # the details are in the log, under the request id


N_LOAD = 16


def test_liveness_answers_in_milliseconds_under_inference_load(server, synthetic_clip):
    img = png(synthetic_clip.images[0])
    stop = threading.Event()
    counts = {"ok": 0, "err": 0}

    def load() -> None:
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=60) as c:
            while not stop.is_set():
                r = c.post("/v1/infer", files={"image": ("f", img)}, data={"camera_id": "cam"})
                counts["ok" if r.status_code == 200 else "err"] += 1

    threads = [threading.Thread(target=load) for _ in range(N_LOAD)]
    for t in threads:
        t.start()
    time.sleep(1.0)
    lat = []
    with httpx.Client(base_url=server.url, timeout=30) as c:
        for _ in range(40):
            t0 = time.perf_counter()
            assert c.get("/healthz").status_code == 200
            lat.append(time.perf_counter() - t0)
            time.sleep(0.05)
    stop.set()
    for t in threads:
        t.join(timeout=60)
    p50, worst = statistics.median(lat), max(lat)
    print(f"healthz under {N_LOAD} concurrent infer clients: p50 {p50 * 1e3:.1f} ms, max {worst * 1e3:.1f} ms, "
          f"{counts['ok']} inferences")
    assert counts["ok"] > 0 and counts["err"] == 0
    assert p50 < 0.1 and worst < 1.0


def _metrics_counts(url: str) -> dict[str, int]:
    counts: dict[str, int] = {}
    for line in httpx.get(url + "/metrics", timeout=30).text.splitlines():
        m = re.match(r'gfm_http_requests_total\{.*status="(\d+)"\} ([0-9.e+]+)', line)
        if m:
            counts[m.group(1)] = counts.get(m.group(1), 0) + int(float(m.group(2)))
    return counts


@pytest.mark.skipif(shutil.which("st") is None and not (Path(sys.executable).parent / "st").exists(),
                    reason="schemathesis is not installed (pip install -e '.[test]')")
def test_schemathesis_finds_no_server_error(server, synthetic_clip):
    # a clip for the operations that need one
    r = httpx.post(server.url + "/v1/clips", files={"file": ("c.zip", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                   data={"camera_id": "cam"}, headers=AUTH, timeout=60)
    assert r.status_code == 201, r.text
    before = _metrics_counts(server.url)
    st = shutil.which("st") or str(Path(sys.executable).parent / "st")
    cmd = [st, "run", server.url + "/openapi.json", "-H", f"Authorization: Bearer {ADMIN}",
           "--checks", "not_a_server_error", "--max-examples", "15", "--max-time", "45", "--workers", "2",
           "--request-timeout", "30", "--seed", "1", "--no-shrink", "--generation-database", "none",
           "--warnings", "off", "--no-color", "--continue-on-failure"]
    start = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=server.data_dir.parent)
    elapsed = time.monotonic() - start
    after = _metrics_counts(server.url)
    delta = {k: after.get(k, 0) - before.get(k, 0) for k in after}
    delta = {k: v for k, v in sorted(delta.items()) if v}
    total = sum(delta.values())
    server_errors = sum(v for k, v in delta.items() if int(k) >= 500)
    print(f"schemathesis: {total} requests in {elapsed:.0f} s; by status {delta}; >= 500: {server_errors}")
    print(proc.stdout[-1500:])
    assert total >= 100, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert server_errors == 0, proc.stdout[-6000:]
    assert httpx.get(server.url + "/healthz").status_code == 200


def test_a_second_server_on_the_same_data_dir_leaves_the_first_ones_job_alone(tmp_path, synthetic_clip):
    env = {"GFM_JOB_LEASE_S": "3"}
    a = LiveServer(tmp_path / "shared", env=env).start()
    b = None
    try:
        httpx.put(a.url + "/v1/cameras/cam", json=synthetic_clip.camera_body()).raise_for_status()
        clip = httpx.post(a.url + "/v1/clips", files={"file": ("c.zip", zip_bytes(synthetic_clip.images,
                                                                                  synthetic_clip.poses))},
                          data={"camera_id": "cam"}, timeout=60).json()["clip"]["id"]
        job = httpx.post(a.url + "/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 5000}).json()
        deadline = time.monotonic() + 120
        while httpx.get(f"{a.url}/v1/adaptations/{job['id']}").json()["state"] != "running":
            assert time.monotonic() < deadline, "job never started"
            time.sleep(0.2)
        workers = a.children()
        assert workers, "no worker process"
        b = LiveServer(tmp_path / "shared", env=env).start()
        time.sleep(4.0)  # longer than a lease: A's heartbeats keep its job
        for srv in (a, b):
            j = httpx.get(f"{srv.url}/v1/adaptations/{job['id']}").json()
            assert j["state"] == "running", j
        assert all(Path(f"/proc/{pid}").exists() for pid in workers), "the first server's worker was stopped"
        # both serve
        assert httpx.get(b.url + "/readyz").json()["ready"] and httpx.get(a.url + "/readyz").json()["ready"]
        # A dies: once its lease expires, B recovers the job (and only then)
        a.kill9()
        deadline = time.monotonic() + 30
        while (j := httpx.get(f"{b.url}/v1/adaptations/{job['id']}").json())["state"] == "running":
            assert time.monotonic() < deadline, "the dead server's job was never recovered"
            time.sleep(0.3)
        assert j["state"] == "interrupted" and "lease" in j["error"], j
    finally:
        a.kill9()
        if b is not None:
            b.stop()
