"""Drives `capstan mcp` with the official Python MCP SDK (`mcp` on PyPI), over stdio and over
streamable HTTP: it lists the tools, completes the coffee mission call by call with the camera
image in every result, reads the map and the session's recording, sees a second call refused
while one runs, cancels the running call and checks that the robot stopped, and (over HTTP) that
a request without the bearer token is refused.

Usage: python tests/mcp_client.py PATH/TO/capstan [stdio|http|both]
Prints one summary line per transport; exits non-zero on the first failure.
"""

import base64
import json
import os
import secrets
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import anyio
from mcp.client.session import ClientSession
from mcp.client.stdio import StdioServerParameters, stdio_client
from mcp.client.streamable_http import streamable_http_client
from mcp.shared._httpx_utils import create_mcp_http_client

TOOLS = {"pick", "open", "close", "drop", "move_base", "look", "done"}
COFFEE = [
    ("look", {}),
    ("open", {"target": "cabinet door"}),
    ("pick", {"target": "yellow bag of coffee beans"}),
    ("drop", {"place": "table"}),
    ("close", {"target": "cabinet door"}),
    ("done", {"summary": "the coffee beans are on the table", "success": True}),
]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# The scene and seed on which the coffee mission succeeds (a fixed, seeded episode).
SERVER_ARGS = ["mcp", "--scene", "kitchen", "--seed", "0", "--no-record"]


def text_of(result):
    return "".join(c.text for c in result.content if c.type == "text")


async def read_json(session, uri):
    read = await session.read_resource(uri)
    return json.loads(read.contents[0].text)


async def exercise(session, label):
    await session.initialize()
    tools = await session.list_tools()
    names = {t.name for t in tools.tools}
    assert names == TOOLS, f"{label}: tools {sorted(names)}"
    pick = next(t for t in tools.tools if t.name == "pick")
    assert pick.input_schema["properties"]["target"]["type"] == "string", pick.input_schema
    resources = {r.uri for r in (await session.list_resources()).resources}
    assert {"capstan://map", "capstan://recording/last"} <= resources, resources
    robot_map = await read_json(session, "capstan://map")
    assert any(p["name"] == "cabinet" for p in robot_map["place"]), robot_map.keys()

    images = 0
    for name, args in COFFEE:
        result = await session.call_tool(name, args)
        assert not result.is_error, f"{label}: {name} {args} failed: {text_of(result)}"
        shown = [c for c in result.content if c.type == "image"]
        assert shown and shown[0].mime_type == "image/png", f"{label}: {name} has no image"
        assert base64.b64decode(shown[0].data)[:8] == PNG_SIGNATURE, f"{label}: {name} image is not a PNG"
        images += 1

    # While a call runs (picking the bag up again: driving, looking, grasping, many steps) a
    # second one is refused, not queued; the first, cancelled, stops the robot; the session
    # goes on.
    before = len((await read_json(session, "capstan://recording/last"))["calls"])
    async with anyio.create_task_group() as tg:
        tg.start_soon(session.call_tool, "pick", {"target": "yellow bag of coffee beans"})
        # The recording resource is readable while a call runs, and names it.
        with anyio.fail_after(60):
            while (await read_json(session, "capstan://recording/last"))["running"] != "pick":
                await anyio.sleep(0.01)
        second = await session.call_tool("look", {})
        tg.cancel_scope.cancel()
    assert second.is_error and "one motion at a time" in text_of(second), f"{label}: {text_of(second)}"
    deadline = time.monotonic() + 120
    cancelled = None
    while time.monotonic() < deadline:
        calls = (await read_json(session, "capstan://recording/last"))["calls"]
        if len(calls) > before:
            cancelled = calls[before]
            break
        await anyio.sleep(0.2)
    assert cancelled is not None, f"{label}: the cancelled call never ended"
    assert cancelled["cancelled"] and not cancelled["success"], f"{label}: {cancelled}"
    after = await session.call_tool("look", {})
    assert not after.is_error, f"{label}: look after the cancel: {text_of(after)}"
    print(
        f"{label}: {len(names)} tools listed; coffee mission completed in {len(COFFEE)} calls, "
        f"{images} images received; a second call while Pick ran was refused; the cancelled Pick stopped "
        f"the robot after {cancelled['steps']} steps "
        f"({cancelled['reason']}: {cancelled['message']})"
    )


async def over_stdio(capstan):
    params = StdioServerParameters(command=capstan, args=SERVER_ARGS)
    async with stdio_client(params) as (read, write):
        async with ClientSession(read, write) as session:
            await exercise(session, "stdio")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def over_http(capstan):
    token = secrets.token_hex(16)
    port = free_port()
    env = dict(os.environ, CAPSTAN_MCP_TOKEN=token)
    server = subprocess.Popen(
        [capstan, *SERVER_ARGS, "--http", f"127.0.0.1:{port}"], env=env, stderr=subprocess.PIPE, text=True
    )
    url = f"http://127.0.0.1:{port}/mcp"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    break
            except OSError:
                if server.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"the HTTP server did not start: {server.stderr.read()}")
                time.sleep(0.2)
        # Without the token: refused before anything runs.
        request = urllib.request.Request(url, data=b"{}", method="POST", headers={"content-type": "application/json"})
        try:
            urllib.request.urlopen(request, timeout=10)
            raise AssertionError("a request without the token was served")
        except urllib.error.HTTPError as e:
            assert e.code == 401, e.code
        client = create_mcp_http_client(headers={"Authorization": f"Bearer {token}"})
        async with client:
            async with streamable_http_client(url, http_client=client) as (read, write):
                async with ClientSession(read, write) as session:
                    await exercise(session, "http")
        print("http: a request without the bearer token was refused (401)")
    finally:
        server.terminate()
        server.wait(timeout=30)


def main():
    capstan = sys.argv[1]
    which = sys.argv[2] if len(sys.argv) > 2 else "both"
    if which in ("stdio", "both"):
        anyio.run(over_stdio, capstan)
    if which in ("http", "both"):
        anyio.run(over_http, capstan)


if __name__ == "__main__":
    main()
