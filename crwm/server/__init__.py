"""`crwm-serve`: the MCP server over stdio (what IDEs and chat apps spawn) or streamable HTTP on localhost."""

from __future__ import annotations

import argparse
import hmac
import ipaddress
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crwm import __version__
from crwm.errors import CRWMError

if TYPE_CHECKING:
    from crwm.server.server import ServerConfig

TOKEN_ENV = "CRWM_SERVE_TOKEN"
DEFAULT_MAX_REQUEST_BYTES = 1024 * 1024

log = logging.getLogger("crwm.server")


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class BearerToken:
    """ASGI middleware: every HTTP request must carry `Authorization: Bearer <token>` (compared in constant time)."""

    def __init__(self, app: Any, token: str) -> None:
        self.app = app
        self.expected = f"Bearer {token}".encode()

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            given = dict(scope.get("headers") or []).get(b"authorization", b"")
            if not hmac.compare_digest(given, self.expected):
                body = b'{"error": "missing or wrong bearer token; send the header Authorization: Bearer <token>"}'
                await send(
                    {
                        "type": "http.response.start",
                        "status": 401,
                        "headers": [
                            (b"content-type", b"application/json"),
                            (b"www-authenticate", b"Bearer"),
                            (b"content-length", str(len(body)).encode()),
                        ],
                    }
                )
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)


def serve(
    config: ServerConfig | None = None,
    transport: str = "stdio",
    host: str = "127.0.0.1",
    port: int = 8000,
    token: str | None = None,
    max_request_bytes: int = DEFAULT_MAX_REQUEST_BYTES,
    allow_hosts: Sequence[str] = (),
) -> None:
    """Run the server until the client goes away (stdio) or the process is stopped (HTTP)."""
    from crwm.server.server import ServerConfig, create_server

    config = config or ServerConfig()
    server = create_server(config)
    if transport == "stdio":
        server.run("stdio")
        return

    import anyio
    import uvicorn
    from mcp.server.transport_security import TransportSecuritySettings

    security = None  # the SDK protects loopback hosts by itself
    if not _is_loopback(host) or allow_hosts:
        # Host and Origin headers must name this server: a page on another site cannot reach it by DNS rebinding.
        names = [host, "127.0.0.1", "localhost", *allow_hosts]
        security = TransportSecuritySettings(
            enable_dns_rebinding_protection=True,
            allowed_hosts=[f"{n}:*" for n in names],
            allowed_origins=[f"{scheme}://{n}:*" for n in names for scheme in ("http", "https")],
        )
    if not _is_loopback(host) and not token:
        log.warning("crwm-serve listens on %s without a token: anyone who can reach it can call the tools.", host)
    app = server.streamable_http_app(host=host, max_request_body_size=max_request_bytes, transport_security=security)
    asgi: Any = BearerToken(app, token) if token else app
    print(
        f"crwm-serve {__version__}: streamable HTTP on http://{host}:{port}/mcp"
        + (" (bearer token required)" if token else ""),
        file=sys.stderr,
        flush=True,
    )
    # log_config=None: uvicorn's own config sends access logs to stdout; ours go to stderr.
    cfg = uvicorn.Config(asgi, host=host, port=port, log_config=None, access_log=False, log_level="warning")
    anyio.run(uvicorn.Server(cfg).serve)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="crwm-serve",
        description="Serve the Causal Reward World Model to an MCP client (IDE, chat app, agent).",
    )
    p.add_argument("--version", action="version", version=f"crwm-serve {__version__}")
    p.add_argument("--model", type=Path, help="CRWM artifact JSON (default: the packaged CRWM).")
    p.add_argument("--pool", type=Path, help="component pool JSON (default: the packaged pool).")
    p.add_argument("--templates", type=Path, help="folder of .j2 prompt templates overriding the packaged ones.")
    p.add_argument(
        "--allow-dir",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="a folder whose trajectory files evaluate_offline_auc may read (repeatable; the packaged ones always).",
    )
    p.add_argument("--transport", choices=("stdio", "streamable-http"), default="stdio")
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address (default 127.0.0.1: this machine only).")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="another host name clients use to reach the HTTP server (repeatable; Host/Origin checks).",
    )
    p.add_argument(
        "--token", default=os.environ.get(TOKEN_ENV), help=f"HTTP bearer token (default: ${TOKEN_ENV}, if set)."
    )
    p.add_argument(
        "--max-request-bytes",
        type=int,
        default=DEFAULT_MAX_REQUEST_BYTES,
        help="largest HTTP request body accepted (default 1 MiB).",
    )
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the command line, check the inputs, then serve."""
    args = build_parser().parse_args(argv)
    # stdout is the protocol on stdio: every log line goes to stderr.
    logging.basicConfig(stream=sys.stderr, level=args.log_level, format="crwm-serve %(levelname)s %(message)s")
    logging.getLogger().setLevel(args.log_level)
    from crwm.server.server import ServerConfig

    problems = [f"--allow-dir {d} is not a folder" for d in args.allow_dir if not d.is_dir()]
    if args.templates is not None and not args.templates.is_dir():
        problems.append(f"--templates {args.templates} is not a folder")
    if args.transport == "stdio" and (args.token or args.host != "127.0.0.1" or args.allow_host):
        problems.append("--token, --host and --allow-host apply to --transport streamable-http only")
    if problems:
        print(f"crwm-serve: {'; '.join(problems)}; fix the argument and start again.", file=sys.stderr)
        return 2
    config = ServerConfig(
        model=args.model,
        pool=args.pool,
        templates=args.templates,
        allow_dirs=tuple(d.resolve() for d in args.allow_dir),
    )
    try:
        _check_inputs(config)
        serve(config, args.transport, args.host, args.port, args.token, args.max_request_bytes, args.allow_host)
    except CRWMError as e:
        print(f"crwm-serve: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


def _check_inputs(config: ServerConfig) -> None:
    """Load what the user named at start-up, so that a wrong path fails now and not at the first call."""
    from crwm.pool import load_pool
    from crwm.tools.model import load_graph

    if config.pool is not None:
        load_pool(config.pool)
    if config.model is not None:
        load_graph(config.model)
    else:
        try:
            load_graph(None)
        except CRWMError as e:
            log.warning("%s The graph tools will answer with this error until a CRWM is available.", e)
