"""app/http_client.py against the real API served over TLS (uvicorn with a self-signed
certificate, as behind an https proxy): verification is on by default, STUDIO_TLS_VERIFY names
a CA bundle or turns it off, and a problem+json answer becomes a ServerError with its detail.
"""

from __future__ import annotations

import shutil
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from app.http_client import TLS_VERIFY_ENV, ServerError, api_client, raise_for_problem
from tests.helpers import ROOT, base_env, free_port, require_or_skip


@pytest.fixture(scope="module")
def https_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    require_or_skip(shutil.which("openssl") is not None, "openssl is needed for a test cert")
    root = tmp_path_factory.mktemp("tls")
    cert, key = root / "cert.pem", root / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                    "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    port = free_port()
    env = base_env({"STUDIO_DATA_DIR": str(root / "data")})
    env.pop("STUDIO_DATABASE_URL", None)
    log = open(root / "server.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "app.main:create_app", "--factory", "--host",
         "127.0.0.1", "--port", str(port), "--ssl-certfile", str(cert), "--ssl-keyfile",
         str(key), "--log-level", "warning"], cwd=ROOT, env=env, stdout=log,
        stderr=subprocess.STDOUT)
    url = f"https://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/api/v1/health", timeout=2,
                             verify=ssl.create_default_context(cafile=cert)).is_success:
                    break
            except httpx.HTTPError:
                pass
            assert proc.poll() is None and time.monotonic() < deadline, \
                (root / "server.log").read_text(errors="replace")[-3000:]
            time.sleep(0.2)
        yield url, cert
    finally:
        proc.terminate()
        proc.wait(15)
        log.close()


def test_tls_is_verified_unless_told_otherwise(https_server: tuple[str, Path],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    url, cert = https_server
    monkeypatch.delenv(TLS_VERIFY_ENV, raising=False)
    with api_client(url, "stu_x") as c, pytest.raises(httpx.ConnectError, match="CERTIFICATE"):
        c.get("health")  # a self-signed certificate is refused by default
    for setting in (str(cert), "0"):
        monkeypatch.setenv(TLS_VERIFY_ENV, setting)
        with api_client(url, "stu_x") as c:
            assert c.get("health").json()["status"] == "ok"


def test_problem_answers_become_server_errors(https_server: tuple[str, Path],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    url, cert = https_server
    monkeypatch.setenv(TLS_VERIFY_ENV, str(cert))
    with api_client(url, "stu_not-a-token") as c:
        resp = c.get("jobs")
        with pytest.raises(ServerError) as info:
            raise_for_problem(resp)
    assert info.value.status == 401 and "invalid or revoked token" in info.value.detail
    assert info.value.problem["title"] == "Unauthorized"
