"""Fuzzing every boundary as a hostile client would: REST routes, MCP tools, zenoh message decoders.

    agentic-diffusion bench fuzz [--json FILE] [--per-route N] [--per-tool N] [--per-decoder N]

1. REST: schemathesis draws ``--per-route`` requests per operation of the server's OpenAPI schema (half
   valid, half schema-violating), plus the issue's hostile requests (``HOSTILE_REQUESTS``), against a real
   uvicorn on loopback with a token; the tools are the stand-ins of ``tests/server/fakes.py`` (the server code
   is the real one). Counts 5xx answers, answers that do not match the schema, and files opened outside the
   allowed folders while serving (a Python audit hook on ``open``).
2. MCP: hypothesis draws ``--per-tool`` argument sets per tool of ``tools.registry`` (plausible values mixed with
   NaN, "Infinity", 2^64, lone surrogates, ESC/NUL/RTL override, unknown arguments) and calls
   ``DroneToolServer.call_tool``; each tool is a stub that records what reached it. Counts exceptions that
   escaped the validation layer and non-finite / unclean values that reached a tool.
3. Link: ``--per-decoder`` payloads per message type (valid messages with random bytes overwritten, then
   resealed so the CRC passes; and random bytes) through ``drone_link.wire.messages.decode``. Counts exceptions
   other than ``MessageError`` and accepted messages that carry a non-finite value.

Every draw is derandomized: the same counts on every run. Writes ``bench/results/fuzz.json``
(``{"metrics": {...flat counts...}, "per_route": ..., "per_tool": ..., "per_decoder": ..., "failures": [...]}``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import hypothesis
import numpy as np
from hypothesis import HealthCheck, Phase
from hypothesis import strategies as st
from pydantic import BaseModel

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "fuzz.json"
TOKEN = "fuzz-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
MAX_FAILURES_KEPT = 20
OUTSIDE_LOG = "opened_outside_allowed.txt"

# ---- hostile values -------------------------------------------------------------------------------------------
HOSTILE_STRINGS = ["NaN", "Infinity", "-Infinity", "inf", "1e999", "\ud800", "a\udfffb", "\x1b[2J", "\u202eabc",
                   "\x00", "/etc/passwd", "/etc/ld.so.conf", "../../../etc/hosts", "scenario1", "top", "fpv",
                   "blue box", "drawer", "", " ", "x" * 3000]
HOSTILE_INTS = [2**31, 2**63, 2**64, -(2**63) - 1, -1, 10**30]


def hostile_scalars() -> st.SearchStrategy:
    return st.one_of(
        st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**70), 2**70), st.sampled_from(HOSTILE_INTS),
        st.text(st.characters(exclude_categories=()), max_size=12), st.sampled_from(HOSTILE_STRINGS),
        st.booleans(), st.none())


def hostile_json() -> st.SearchStrategy:
    return st.recursive(hostile_scalars(), lambda kids: st.lists(kids, max_size=4)
                        | st.dictionaries(st.text(max_size=8), kids, max_size=3), max_leaves=8)


def _plausible(schema: dict[str, Any], defs: dict[str, Any], depth: int = 0) -> st.SearchStrategy:
    """A value of the JSON schema's shape (what a well-meaning client sends), small and mostly valid."""
    if "$ref" in schema:
        return _plausible(defs[schema["$ref"].rsplit("/", 1)[-1]], defs, depth)
    for key in ("anyOf", "oneOf"):
        if key in schema:
            return st.one_of([_plausible(s, defs, depth) for s in schema[key]])
    if "enum" in schema:
        return st.sampled_from(schema["enum"])
    if "const" in schema:
        return st.just(schema["const"])
    kind = schema.get("type")
    if kind == "number":
        return st.floats(-3.0, 3.0)
    if kind == "integer":
        return st.integers(0, 12)
    if kind == "boolean":
        return st.booleans()
    if kind == "null":
        return st.none()
    if kind == "string":
        return st.sampled_from(["blue box", "drawer", "fire extinguisher", "landing site", "g-1", "plan-1", "why"])
    if kind == "array" and depth < 3:
        if "prefixItems" in schema:
            return st.tuples(*[_plausible(s, defs, depth + 1) for s in schema["prefixItems"]]).map(list)
        item = _plausible(schema.get("items", {}), defs, depth + 1)
        return st.lists(item, min_size=schema.get("minItems", 0), max_size=min(schema.get("maxItems", 3), 3))
    if kind == "object" and depth < 3:
        return st.fixed_dictionaries({k: _plausible(v, defs, depth + 1)
                                      for k, v in schema.get("properties", {}).items()
                                      if k in schema.get("required", [])})
    return hostile_scalars()


def tool_arguments(model: type[BaseModel]) -> st.SearchStrategy[dict[str, Any]]:
    """Argument dicts for ``model``: each field plausible or hostile, sometimes an unknown argument too."""
    schema = model.model_json_schema()
    defs = schema.get("$defs", {})
    fields = {name: st.one_of(_plausible(sub, defs), hostile_json())
              for name, sub in schema.get("properties", {}).items()}
    required = {k: v for k, v in fields.items() if k in schema.get("required", [])}
    optional = {k: v for k, v in fields.items() if k not in required}
    base = st.fixed_dictionaries(required, optional=optional)
    extra = st.dictionaries(st.sampled_from(["geofence", "debug", "path", "__class__"]), hostile_json(), max_size=1)
    return st.tuples(base, extra).map(lambda t: {**t[0], **t[1]})


def drive(strategy: st.SearchStrategy, n: int, check: Callable[[Any], None]) -> None:
    """Call ``check`` on ``n`` derandomized draws of ``strategy`` (failures are counted by ``check``, not raised)."""
    @hypothesis.settings(max_examples=n, derandomize=True, database=None, deadline=None,
                         suppress_health_check=list(HealthCheck), phases=[Phase.explicit, Phase.generate])
    @hypothesis.given(strategy)
    def body(value: Any) -> None:
        check(value)

    try:
        body()
    except hypothesis.errors.Unsatisfiable:
        pass  # e.g. no schema-violating request exists for a route without parameters


def non_finite_or_unclean(value: Any) -> str | None:
    """Where a validated input still holds a non-finite number or refused text (None: clean)."""
    from world.validation import check_text

    if isinstance(value, BaseModel):
        value = value.model_dump()
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, str):
        try:
            check_text(value)
        except ValueError as exc:
            return str(exc)
    if isinstance(value, dict):
        value = list(value.values())
    if isinstance(value, (list, tuple)):
        for v in value:
            found = non_finite_or_unclean(v)
            if found:
                return found
    return None


class Tally:
    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()
        self.failures: list[str] = []

    def fail(self, key: str, detail: str) -> None:
        self.counts[key] += 1
        if len(self.failures) < MAX_FAILURES_KEPT:
            self.failures.append(f"{key}: {detail[:300]}")


# ---- 1. REST --------------------------------------------------------------------------------------------------
# The reproductions: each must be refused (4xx) and none may read a file or answer 5xx.
HOSTILE_REQUESTS: list[tuple[str, str, dict[str, Any]]] = [
    ("POST", "/missions", {"json": {"instruction": "x", "scenario": "/etc/ld.so.conf"}}),
    ("POST", "/missions", {"json": {"instruction": "x", "scenario": "../../../etc/hosts"}}),
    ("POST", "/missions", {"json": {"instruction": "x", "scenario": "scenario1.yaml"}}),
    ("POST", "/missions", {"content": b'{"instruction": "x", "seed": NaN}'}),
    ("POST", "/missions", {"content": b'{"instruction": "x", "seed": Infinity}'}),
    ("POST", "/missions", {"content": b'{"instruction": "x", "seed": -Infinity}'}),
    ("POST", "/missions", {"content": b'{"instruction": "\\ud800"}'}),
    ("POST", "/chat", {"content": b'{"message": "find \\udfff"}'}),
    ("POST", "/missions", {"json": {"instruction": "find \x1b[2J the box"}}),
    ("POST", "/missions", {"json": {"instruction": "find the \u202exob eulb"}}),
    ("POST", "/missions", {"json": {"instruction": "find\x00"}}),
    ("POST", "/missions", {"json": {"instruction": "x", "seed": 2**64}}),
    ("GET", "/missions", {"params": {"offset": str(2**63)}}),
    ("GET", "/missions", {"params": {"offset": str(2**64)}}),
    ("GET", "/missions", {"params": {"status": "x"}}),
    ("GET", "/missions/m-none/events", {"params": {"after": str(2**63)}}),
    ("GET", "/missions/m-none/events/stream", {"params": {"after": str(2**64)}}),
    ("GET", "/drone/state/stream", {"params": {"hz": "NaN"}}),
]


def audit_file_opens(allowed: list[Path], log_path: Path) -> None:
    """From now on, append every file this process opens outside ``allowed`` folders to ``log_path``."""
    roots = [str(p.resolve()) for p in allowed]
    log_file = open(log_path, "a", buffering=1)  # noqa: SIM115 - open for the process's life
    busy = threading.local()

    def hook(event: str, args: tuple) -> None:
        if event != "open" or getattr(busy, "on", False) or not isinstance(args[0], (str, bytes, Path)):
            return
        name = args[0].decode() if isinstance(args[0], bytes) else str(args[0])
        if name.startswith("<"):  # a pseudo file name ('<unknown>', '<string>'): nothing is read
            return
        path = str(Path(name).resolve())
        if not any(path == r or path.startswith(r + "/") for r in roots):
            busy.on = True  # writing the log must not re-enter the hook
            try:
                log_file.write(path + "\n")
            finally:
                busy.on = False

    sys.addaudithook(hook)


def _allowed_folders(data_dir: Path) -> list[Path]:
    import matplotlib

    from sim.scenario import SCENARIO_DIR

    # the project's own code and data (imports, prompts, the dashboard's static files), Python's, the
    # harness's own state; nothing else: no /etc, no home directory, no file a request names
    packages = [REPO / name for name in ("server", "tools", "planners", "control", "drone_link", "sim", "world",
                                         "training", "bench", "prompts", "tests")]
    # an editable install keeps the distribution's metadata beside the code; importlib.metadata reads it
    packages.append(REPO / "agentic_diffusion.egg-info")
    prefixes = {Path(sys.prefix), Path(sys.base_prefix), Path(sys.exec_prefix)}
    return [data_dir, SCENARIO_DIR, *packages, REPO / ".hypothesis", *prefixes, Path(matplotlib.get_cachedir()),
            Path("/dev/urandom"), Path("/proc/self"), Path("/proc/cpuinfo"), Path("/proc/meminfo"),
            Path("/sys/fs/cgroup"), Path("/sys/devices/system/cpu"), Path("/etc/localtime")]


@contextmanager
def fuzz_server(data_dir: Path) -> Iterator[str]:
    """A real uvicorn on a free loopback port in a child process (hypothesis in this process changes the
    recursion limit, which CPython 3.11 does not tolerate in a thread compiling code at the time), serving the
    stand-in tools of ``tests/server/fakes.py``; it logs its own file opens outside the allowed folders to
    ``data_dir / OUTSIDE_LOG``. Yields the base URL."""
    import httpx

    from tests.server.conftest import free_port

    port = free_port()
    cmd = [sys.executable, "-m", "server.cli", "bench", "fuzz", "--serve", str(port), "--data-dir", str(data_dir)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the fuzz server did not start (exit {proc.poll()}); run {' '.join(cmd)}")
            time.sleep(0.2)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()


def serve_fuzz_target(port: int, data_dir: Path) -> int:
    import uvicorn

    from server.app import create_app
    from server.settings import Settings
    from tests.server.fakes import FAKE_TOOLS, FakeContext

    settings = Settings(api_token=TOKEN, data_dir=data_dir, workers=2, port=port)
    app = create_app(settings, tools=FAKE_TOOLS, context=FakeContext())
    audit_file_opens(_allowed_folders(data_dir), data_dir / OUTSIDE_LOG)
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning")
    return 0


def _check_rest_case(case: Any, url: str, tally: Tally, per_route: Counter[str]) -> None:
    from schemathesis.checks import not_a_server_error
    from schemathesis.specs.openapi.checks import content_type_conformance, response_schema_conformance

    per_route[f"{case.operation.method.upper()} {case.operation.path}"] += 1
    tally.counts["rest_requests"] += 1
    try:
        response = case.call(base_url=url, headers=AUTH, timeout=20)
    except Exception as exc:  # noqa: BLE001 - a dropped connection is what a crash looks like from outside
        tally.fail("rest_transport_errors", f"{case.operation.path}: {type(exc).__name__}")
        return
    if response.status_code >= 500:
        tally.fail("rest_server_errors", f"{case.method} {case.formatted_path} -> {response.status_code}")
        return
    try:
        case.validate_response(response, checks=[not_a_server_error, response_schema_conformance,
                                                 content_type_conformance], headers=AUTH)
    except Exception as exc:  # noqa: BLE001 - schemathesis raises a failure group per broken check
        tally.fail("rest_schema_mismatches", f"{case.method} {case.formatted_path}: {str(exc)[:200]}")


def fuzz_rest(per_route: int, tally: Tally) -> dict[str, int]:
    import httpx
    import schemathesis
    from schemathesis import GenerationMode

    counts: Counter[str] = Counter()
    with tempfile.TemporaryDirectory(prefix="ad-fuzz-") as tmp:
        data_dir = Path(tmp)
        with fuzz_server(data_dir) as url:
            schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
            for result in schema.get_all_operations():
                op = result.ok()
                if op.path == "/drone/state/stream":  # an endless stream: its one parameter is a hostile request
                    continue
                for mode, n in ((GenerationMode.POSITIVE, per_route - per_route // 2),
                                (GenerationMode.NEGATIVE, per_route // 2)):
                    drive(op.as_strategy(generation_mode=mode), n,
                          lambda case: _check_rest_case(case, url, tally, counts))
            with httpx.Client(base_url=url, headers=AUTH, timeout=20) as client:
                for method, path, kwargs in HOSTILE_REQUESTS:
                    tally.counts["rest_hostile_requests"] += 1
                    r = client.request(method, path, **kwargs)
                    if not 400 <= r.status_code < 500:
                        tally.fail("rest_hostile_not_refused", f"{method} {path} {kwargs} -> {r.status_code}")
        outside = data_dir / OUTSIDE_LOG
        for path in outside.read_text().splitlines() if outside.exists() else []:
            tally.fail("file_reads_outside_allowed", path)
    return dict(counts)


# ---- 2. MCP tools ----------------------------------------------------------------------------------------------
def recording_tools(reached: list[tuple[str, Any]]) -> list[Any]:
    """Every tool of ``tools.registry`` with its real input / output models; the body records its input and
    refuses (a domain error), so what is measured is the boundary alone."""
    from dataclasses import replace

    from tools.errors import InvalidRequest
    from tools.registry import TOOLS

    def stub(name: str):
        def func(ctx: Any, inp: BaseModel, progress: Any = None) -> BaseModel:
            reached.append((name, inp))
            raise InvalidRequest("fuzz stub: arguments recorded")
        return func

    return [replace(spec, func=stub(spec.name)) for spec in TOOLS]


def fuzz_tools(per_tool: int, tally: Tally) -> dict[str, int]:
    from mcp.server.mcpserver.exceptions import ToolError, UnexpectedToolError

    from server.mcp_server import build_mcp_server
    from server.tool_runtime import ToolRuntime

    reached: list[tuple[str, Any]] = []
    runtime = ToolRuntime(recording_tools(reached), context=SimpleNamespace(), workers=1)  # stubs need no world
    server = build_mcp_server(runtime, instructions="fuzz")
    loop = asyncio.new_event_loop()
    counts: Counter[str] = Counter()

    def check(name: str, arguments: dict[str, Any]) -> None:
        counts[name] += 1
        tally.counts["mcp_calls"] += 1
        before = len(reached)
        try:
            loop.run_until_complete(server.call_tool(name, arguments))
        except UnexpectedToolError as exc:
            tally.fail("mcp_unexpected_errors", f"{name} {arguments!r}: {exc.__cause__!r}")
        except ToolError:
            pass  # refused with a reason: what the boundary is for
        except Exception as exc:  # noqa: BLE001
            tally.fail("mcp_unexpected_errors", f"{name} {arguments!r}: {exc!r}")
        for _, inp in reached[before:]:
            tally.counts["mcp_calls_reaching_tool"] += 1
            found = non_finite_or_unclean(inp)
            if found:
                tally.fail("mcp_non_finite_reaching_tool", f"{name}: {found}")
            extra = set(arguments) - set(type(inp).model_fields)
            if extra:
                tally.fail("mcp_unknown_arguments_accepted", f"{name}: {sorted(extra)}")

    try:
        for name, spec in runtime.tools.items():
            drive(tool_arguments(spec.input_model), per_tool, lambda args, name=name: check(name, args))
    finally:
        loop.close()
        runtime.close()
    return dict(counts)


# ---- 3. link decoders -----------------------------------------------------------------------------------------
def valid_link_messages() -> dict[str, bytes]:
    from control.quadrotor import hover_state
    from drone_link.wire.messages import (
        CommandMsg,
        Encoder,
        EventCode,
        EventMsg,
        Mode,
        PathMsg,
        RefFlags,
        RefMsg,
        ReplyMsg,
        StateFlags,
        StateMsg,
    )

    enc = Encoder(epoch=7)
    bodies = {
        "REF": RefMsg(2, 1.5, RefFlags.FOLLOW),
        "STATE": StateMsg(1.0, hover_state((0.1, -0.2, 1.0)), Mode.TRACK, StateFlags.AIRBORNE, 3, 0.5, 41, 1.2,
                          1.5, 2),
        "EVENT": EventMsg(3.0, EventCode.TRANSITION, Mode.TRACK, Mode.HOLD, "reference 0.5 s old"),
        "CMD": CommandMsg(1.25),
        "REPLY": ReplyMsg(False, Mode.HOLD, "why not"),
        "PATH": PathMsg(5, np.array([[0, 0, 1], [1.0, 0.5, 1.2], [1.5, 0.5, 1.2]])),
    }
    return {name: enc.encode(body, stamp=10.0) for name, body in bodies.items()}


def reseal(raw: bytes) -> bytes:
    """The payload with a correct CRC (so the checks behind the CRC are the ones exercised)."""
    body = raw[:-4]
    return body + struct.pack("<I", zlib.crc32(body))


def mutated_payloads(valid: bytes) -> st.SearchStrategy[bytes]:
    """``valid`` with a few bytes overwritten (resealed or not), including NaN / inf patterns, or random bytes."""
    specials = [struct.pack("<d", v) for v in (math.nan, math.inf, -math.inf, 1e308)] + \
               [struct.pack("<f", v) for v in (math.nan, math.inf, 3e38)]

    def overwrite(args: tuple[int, bytes, bool]) -> bytes:
        offset, patch, sealed = args
        offset %= max(1, len(valid))
        raw = valid[:offset] + patch + valid[offset + len(patch):]
        return reseal(raw[:len(valid)]) if sealed else raw

    mutation = st.tuples(st.integers(0, 4096), st.one_of(st.binary(min_size=1, max_size=8), st.sampled_from(specials)),
                         st.booleans()).map(overwrite)
    return st.one_of(mutation, st.binary(max_size=64), st.binary(max_size=64).map(lambda b: reseal(valid[:22] + b)))


def carries_non_finite(body: Any) -> bool:
    for value in getattr(body, "__slots__", ()):
        v = getattr(body, value)
        arr = np.asarray(v) if isinstance(v, (float, np.ndarray)) else None
        if arr is not None and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            return True
    return False


def fuzz_link(per_decoder: int, tally: Tally) -> dict[str, int]:
    from drone_link.wire.messages import MessageError, MsgType, decode

    counts: Counter[str] = Counter()

    def check(name: str, payload: bytes) -> None:
        counts[name] += 1
        tally.counts["link_payloads"] += 1
        try:
            msg = decode(payload, MsgType[name])
        except MessageError:
            tally.counts["link_rejected"] += 1
            return
        except Exception as exc:  # noqa: BLE001
            tally.fail("link_decoder_exceptions", f"{name} {payload.hex()}: {exc!r}")
            return
        tally.counts["link_accepted"] += 1
        if not math.isfinite(msg.header.stamp) or carries_non_finite(msg.body):
            tally.fail("link_non_finite_accepted", f"{name} {payload.hex()}")
        text = getattr(msg.body, "text", None) or getattr(msg.body, "reason", None)
        if text and non_finite_or_unclean(text):
            tally.fail("link_unclean_text_accepted", f"{name} {payload.hex()}")

    for name, valid in valid_link_messages().items():
        drive(mutated_payloads(valid), per_decoder, lambda payload, name=name: check(name, payload))
    return dict(counts)


# ---- CLI -------------------------------------------------------------------------------------------------------
METRIC_KEYS = ["rest_requests", "rest_hostile_requests", "rest_server_errors", "rest_schema_mismatches",
               "rest_transport_errors", "rest_hostile_not_refused", "file_reads_outside_allowed", "mcp_calls",
               "mcp_calls_reaching_tool", "mcp_unexpected_errors", "mcp_non_finite_reaching_tool",
               "mcp_unknown_arguments_accepted", "link_payloads", "link_accepted", "link_rejected",
               "link_decoder_exceptions", "link_non_finite_accepted", "link_unclean_text_accepted"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=RESULTS, help=f"results file (default {RESULTS})")
    parser.add_argument("--per-route", type=int, default=200, help="requests per REST operation")
    parser.add_argument("--per-tool", type=int, default=500, help="argument sets per MCP tool")
    parser.add_argument("--per-decoder", type=int, default=2000, help="payloads per link message type")
    parser.add_argument("--serve", type=int, metavar="PORT", help=argparse.SUPPRESS)  # the REST target (child)
    parser.add_argument("--data-dir", type=Path, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    if args.serve is not None:
        return serve_fuzz_target(args.serve, args.data_dir)
    tally = Tally()
    t0 = time.perf_counter()
    per_route = fuzz_rest(args.per_route, tally)
    per_tool = fuzz_tools(args.per_tool, tally)
    per_decoder = fuzz_link(args.per_decoder, tally)
    metrics = {key: int(tally.counts.get(key, 0)) for key in METRIC_KEYS}
    metrics["duration_s"] = round(time.perf_counter() - t0, 1)
    out = {"metrics": metrics, "settings": {"per_route": args.per_route, "per_tool": args.per_tool,
                                            "per_decoder": args.per_decoder, "derandomized": True},
           "per_route": per_route, "per_tool": per_tool, "per_decoder": per_decoder, "failures": tally.failures}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2))
    for key, value in metrics.items():
        print(f"{key:<34}{value:>10}")
    print(f"wrote {args.json}")
    bad = [k for k in METRIC_KEYS if k not in ("rest_requests", "rest_hostile_requests", "mcp_calls",
                                               "mcp_calls_reaching_tool", "link_payloads", "link_accepted",
                                               "link_rejected") and metrics[k]]
    return 1 if bad else 0

