"""The studio answers only its user (issue 14, item 5): real HTTP requests against a real
`assemblage studio` process on 127.0.0.1 — Host names, Origin on the websocket and on uploads,
the token, the upload limit while the body streams, nosniff."""

from __future__ import annotations

import http.client
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from assemblage.store import Store
from assemblage.studio.security import StudioAccess, is_loopback
from assemblage.studio.session import MAX_UPLOAD, StudioSession, StudioSettings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Studio:
    """`assemblage studio` as a child process on 127.0.0.1 (its first lines of output kept)."""

    def __init__(self, data: Path, *extra: str):
        self.port = free_port()
        self.log_path = data / f"studio-{time.time_ns()}.log"
        log = open(self.log_path, "w")
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST", "NICEGUI"))}
        env["PYTHONPATH"] = os.pathsep.join(sys.path)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "assemblage", "studio", "--data", str(data), "--session",
             "s", "--port", str(self.port), *extra],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
        )  # fmt: skip
        log.close()
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"studio exited: {self.log_path.read_text()[-2000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.2)
        raise RuntimeError("studio did not start within 90 s")

    @property
    def output(self) -> str:
        return self.log_path.read_text()

    def request(self, method: str, path: str = "/", *, host: str | None = None, headers=None,
                body=None) -> http.client.HTTPResponse:  # fmt: skip
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        conn.putrequest(method, path, skip_host=True)
        conn.putheader("Host", host or f"127.0.0.1:{self.port}")
        for k, v in (headers or {}).items():
            conn.putheader(k, v)
        if body is not None:
            conn.putheader("Content-Length", str(len(body)))
        conn.endheaders(body)
        response = conn.getresponse()
        response.text = response.read().decode("utf-8", "replace")
        conn.close()
        return response

    def raw(self, head: str, body_chunks=(), timeout: float = 30) -> str:
        """Send a raw request head (and chunks), return the status line and what came back."""
        with socket.create_connection(("127.0.0.1", self.port), timeout=timeout) as s:
            s.sendall(head.encode())
            try:
                for chunk in body_chunks:
                    s.sendall(chunk)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the studio stopped reading: the answer is waiting
            data = b""
            try:
                while True:  # to the end of the first answer's body (or the connection)
                    head, _, body = data.partition(b"\r\n\r\n")
                    length = re.search(rb"(?i)content-length: *(\d+)", head)
                    if _ and (b" 101 " in head[:16] or (length and len(body) >= int(length[1]))):
                        break
                    more = s.recv(65536)
                    if not more:
                        break
                    data += more
            except (ConnectionResetError, TimeoutError):
                pass
        return data.decode("latin-1")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("studio-security")
    store = Store(folder)
    StudioSession.open(store, "s", settings=StudioSettings(n=16, seed=3, preview=(64, 48)))
    store.close()
    return folder


@pytest.fixture(scope="module")
def studio(data):
    s = Studio(data)
    yield s
    s.stop()


def ws_head(studio, origin: str | None, host: str | None = None) -> str:
    lines = [
        "GET /_nicegui_ws/socket.io/?EIO=4&transport=websocket HTTP/1.1",
        f"Host: {host or f'127.0.0.1:{studio.port}'}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
    ]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    return "\r\n".join(lines) + "\r\n\r\n"


def test_the_studio_answers_its_own_host_names(studio):
    for host in (f"127.0.0.1:{studio.port}", f"localhost:{studio.port}"):
        r = studio.request("GET", "/", host=host)
        assert r.status == 200, (host, r.status, r.text[:200])
        assert r.getheader("X-Content-Type-Options") == "nosniff"


def test_another_host_name_is_refused(studio):
    """DNS rebinding: a page of evil.example whose name now points at 127.0.0.1."""
    for path in ("/", "/files/previews/x.png", "/_nicegui_ws/socket.io/?EIO=4&transport=polling"):
        r = studio.request("GET", path, host=f"evil.example:{studio.port}")
        assert r.status == 400 and "host 'evil.example' is not one" in r.text, r.text


def test_the_websocket_checks_its_origin(studio):
    refused = studio.raw(ws_head(studio, "http://evil.example"))
    assert refused.startswith("HTTP/1.1 403"), refused[:200]
    other_port = studio.raw(ws_head(studio, f"http://127.0.0.1:{studio.port + 1}"))
    assert other_port.startswith("HTTP/1.1 403"), other_port[:200]
    own = studio.raw(ws_head(studio, f"http://127.0.0.1:{studio.port}"))
    assert own.startswith("HTTP/1.1 101"), own[:200]


def test_uploads_check_their_origin(studio):
    r = studio.request(
        "POST",
        "/_nicegui/client/x/upload/1",
        headers={"Origin": "http://evil.example", "Content-Type": "application/octet-stream"},
        body=b"x" * 10,
    )
    assert r.status == 403 and "origin 'http://evil.example' is not this studio" in r.text


def test_an_oversized_upload_is_refused_before_its_body_is_read(studio):
    head = (
        "POST /_nicegui/client/x/upload/1 HTTP/1.1\r\n"
        f"Host: 127.0.0.1:{studio.port}\r\n"
        "Content-Type: application/octet-stream\r\n"
        f"Content-Length: {10 * MAX_UPLOAD}\r\n\r\n"
    )
    t = time.monotonic()
    answer = studio.raw(head)  # not a byte of the body sent
    assert answer.startswith("HTTP/1.1 413"), answer[:200]
    assert "larger than the upload limit" in answer and time.monotonic() - t < 10


def upload_url(studio) -> str:
    """The address of a real upload field (the setup page's), registered by opening the page."""
    page = studio.request("GET", "/setup").text
    urls = re.findall(r"/_nicegui/client/[\w-]+/upload/\d+", page)
    assert urls, page[:500]
    return urls[0]


def test_a_streamed_upload_is_stopped_at_the_limit(studio):
    head = (
        f"POST {upload_url(studio)} HTTP/1.1\r\n"
        f"Host: 127.0.0.1:{studio.port}\r\n"
        "Content-Type: multipart/form-data; boundary=XyZ\r\n"
        "Transfer-Encoding: chunked\r\n\r\n"
    )
    piece = 1024 * 1024
    chunk = f"{piece:x}\r\n".encode() + b"x" * piece + b"\r\n"
    part = (
        b"--XyZ\r\nContent-Disposition: form-data; name=file; filename=big.png\r\n"
        b"Content-Type: image/png\r\n\r\n"
    )
    sent = []

    def chunks():
        yield f"{len(part):x}\r\n".encode() + part + b"\r\n"
        for _ in range(3 * MAX_UPLOAD // piece):  # three times the limit, if nobody stops it
            sent.append(piece)
            yield chunk

    answer = studio.raw(head, chunks())
    assert answer.startswith("HTTP/1.1 413"), answer[:200]
    assert sum(sent) < 2 * MAX_UPLOAD  # stopped while streaming, not after the whole body


def test_a_required_token_is_asked_for_and_kept_in_a_cookie(data):
    s = Studio(data, "--require-token")
    try:
        token = re.search(r"\?token=([\w-]+)", s.output)
        deadline = time.monotonic() + 10
        while token is None and time.monotonic() < deadline:
            time.sleep(0.2)
            token = re.search(r"\?token=([\w-]+)", s.output)
        assert token, s.output
        token = token.group(1)
        r = s.request("GET", "/")
        assert r.status == 403 and "needs the token printed at its start" in r.text
        assert s.request("GET", "/?token=wrong").status == 403
        r = s.request("GET", f"/?token={token}")
        assert r.status == 200
        cookie = r.getheader("Set-Cookie")
        assert cookie.startswith(f"assemblage_token={token}") and "HttpOnly" in cookie
        assert "SameSite=Strict" in cookie
        assert s.request("GET", "/", headers={"Cookie": cookie.split(";")[0]}).status == 200
        assert s.raw(ws_head(s, f"http://127.0.0.1:{s.port}")).startswith("HTTP/1.1 403")
    finally:
        s.stop()


def test_listening_beyond_loopback_always_needs_a_token():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    wide = StudioAccess.for_listening("0.0.0.0", allow_hosts=["studio.lan"])
    assert wide.token and "studio.lan" in wide.allowed_hosts and "0.0.0.0" not in wide.allowed_hosts
    assert wide.url("0.0.0.0", 8080) == f"http://127.0.0.1:8080/?token={wide.token}"
    assert StudioAccess.for_listening("192.168.1.5").allowed_hosts >= {"192.168.1.5", "localhost"}
    assert StudioAccess.for_listening("127.0.0.1").token is None
