"""The link over TLS between two real stations: a slave serving https/wss with its own
certificate, a master trusting it (`TELETHERM_LINK_CA_FILE`), and a master that does not trust
it never links (the certificate is checked, not merely encrypted)."""

from __future__ import annotations

import ssl
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.remote.stations import station
from tests.support.server import JSON_HEADERS, ServerProcess, json_body, parse_body
from tests.support.tiers import tier
from tests.support.wait import wait_until


class TlsStation(ServerProcess):
    """A `ServerProcess` that serves https, trusting only `cafile`."""

    cafile: Path

    @property
    def base(self) -> str:
        return f"https://127.0.0.1:{self.port}"

    def _verify(self) -> ssl.SSLContext:
        return ssl.create_default_context(cafile=str(self.cafile))

    def wait_ready(self, timeout_s: float = 180.0) -> dict[str, Any]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            assert self.proc is not None and self.proc.poll() is None, self.log()[-3000:]
            try:
                r = httpx.get(self.base + "/api/health", verify=self._verify(), timeout=15)
                if r.status_code == 200 and r.json()["loop"].get("ticks", 0) > 0:
                    return dict(r.json())
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise AssertionError(f"TLS station not ready:\n{self.log()[-3000:]}")

    def request(
        self, method: str, path: str, body: Any = None, auth: bool = True, timeout_s: float = 30.0
    ) -> tuple[int, Any]:
        r = httpx.request(
            method, self.base + path, content=json_body(body), verify=self._verify(),
            headers={**(self.auth if auth else {}), **JSON_HEADERS}, timeout=timeout_s,
        )  # fmt: skip
        return r.status_code, parse_body(r)


def self_signed(directory: Path) -> tuple[Path, Path]:
    cert, key = directory / "slave.pem", directory / "slave.key"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
         "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
         "-keyout", str(key), "-out", str(cert)],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    return cert, key


@pytest.fixture(scope="module")
@tier("process")
def tls_slave(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TlsStation]:
    root = tmp_path_factory.mktemp("tls")
    cert, key = self_signed(root)
    plain = station(root / "slave", "slave", "--ssl-certfile", str(cert), "--ssl-keyfile", str(key))
    slave = TlsStation(plain.data_dir, args=plain.args, env=plain.env)
    slave.cafile = cert
    try:
        yield slave.start()
    finally:
        slave.kill()


def test_a_master_that_trusts_the_slaves_certificate_links_over_wss(
    tls_slave: TlsStation,
) -> None:
    root = tls_slave.data_dir.parent
    master = station(root / "master", "master", "--slave", tls_slave.base)
    master.env["TELETHERM_LINK_CA_FILE"] = str(tls_slave.cafile)
    with master:
        link = wait_until(
            lambda: (m := master.health()["link"])["state"] == "up" and m,
            what="the link up over TLS",
        )
        assert link["peer"].startswith("wss://")
        wait_until(lambda: tls_slave.health()["link"]["state"] == "up", what="slave's side up")


def test_a_master_that_does_not_trust_it_never_links(tls_slave: TlsStation) -> None:
    root = tls_slave.data_dir.parent
    with station(root / "untrusting", "master", "--slave", tls_slave.base) as master:
        link = wait_until(
            lambda: (m := master.health()["link"])["connect_errors"] >= 2 and m,
            what="failed dials",
        )
        assert "CERTIFICATE_VERIFY_FAILED" in link["last_connect_error"], link
        assert link["state"] != "up" and link["sessions"] == 0
