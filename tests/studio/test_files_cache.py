"""The store's files under versioned URLs are cacheable for good; anything else is untouched."""

from __future__ import annotations

import asyncio

from assemblage.studio.app import ImmutableFiles


def _fetch(path: str, query: bytes, status: int = 200, method: str = "GET") -> dict:
    async def inner(scope, receive, send):
        await send({"type": "http.response.start", "status": status, "headers": [(b"a", b"b")]})
        await send({"type": "http.response.body", "body": b"png"})

    sent = []

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "method": method, "path": path, "query_string": query}
    asyncio.run(ImmutableFiles(inner)(scope, None, send))
    return dict(sent[0]["headers"])


def test_versioned_store_files_are_immutable_and_others_are_not():
    headers = _fetch("/files/previews/abc.png", b"v=123")
    assert headers[b"cache-control"] == ImmutableFiles.CACHE and headers[b"a"] == b"b"
    assert b"cache-control" not in _fetch("/files/previews/abc.png", b"")  # no version
    assert b"cache-control" not in _fetch("/", b"v=1")  # a page
    assert b"cache-control" not in _fetch("/files/x.png", b"v=1", status=404)
    assert b"cache-control" not in _fetch("/files/x.png", b"v=1", method="POST")
