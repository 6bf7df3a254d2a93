from __future__ import annotations

import socket
import threading
import time

import pytest

from server.mcp_server import build_mcp_server
from server.settings import Settings
from server.tool_runtime import ToolRuntime
from tests.server.fakes import BROKEN_TOOL, FAKE_TOOLS, FakeContext

TOKEN = "test-token-0123456789abcdef"


@pytest.fixture
def anyio_backend():
    return "asyncio"


@pytest.fixture
def fake_ctx():
    return FakeContext()


@pytest.fixture
def runtime(fake_ctx):
    rt = ToolRuntime([*FAKE_TOOLS, BROKEN_TOOL], fake_ctx, workers=2)
    yield rt
    rt.close()


@pytest.fixture
def mcp_server(runtime):
    return build_mcp_server(runtime)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RunningServer:
    """A real uvicorn server on a free loopback port, in a background thread."""

    def __init__(self, app, port: int) -> None:
        import uvicorn

        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                                                    lifespan="on"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> "RunningServer":
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


def make_settings(tmp_path, **kw) -> Settings:
    base = dict(api_token=TOKEN, db_path=tmp_path / "missions.sqlite3", artifacts_dir=tmp_path / "artifacts",
                workers=2)
    base.update(kw)
    return Settings(**base)
