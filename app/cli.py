"""The ``studio`` command: serve, worker, token, import, train, evaluate.

The names are stable: docs/architecture.md, "CLI"."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

TOKEN_ENV = "STUDIO_TOKEN"
Command = Callable[[argparse.Namespace], int]


def _write_secret(path: Path, secret: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secret + "\n")
    os.chmod(path, 0o600)


def ensure_token_file(db, path: Path, role: str, name: str) -> str:  # type: ignore[no-untyped-def]
    """The token kept in ``path`` (0600); created (and stored hashed) when absent or dead."""
    from app.services import tokens

    if path.is_file():
        secret = path.read_text().strip()
        with db.session() as s:
            row = tokens.lookup(s, secret)
            if row is not None and row.role == role:
                return secret
    with db.session() as s:
        _, secret = tokens.create_token(s, role, name)
    _write_secret(path, secret)
    return secret


# --- serve ---------------------------------------------------------------------------------

def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.db import Database
    from app.main import create_app
    from app.settings import get_settings
    from storage.migrate import upgrade

    settings = get_settings()
    host = args.host or settings.host
    port = settings.port if args.port is None else args.port
    settings.data_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    db = Database(settings.db_url)
    upgrade(db.engine)
    admin_path = settings.data_dir / "admin-token"
    admin_secret = ensure_token_file(db, admin_path, "admin", "admin (studio serve)")
    worker_secret = None
    if args.workers > 0:
        worker_secret = ensure_token_file(db, settings.data_dir / "worker-token", "worker",
                                          "local worker (studio serve)")
    if not args.no_examples:
        install_examples(db, settings)
    db.dispose()
    app = create_app(settings, migrate=False)
    # no per-message deflate: the studio relay forwards viser's frames as they are (viser
    # itself turns compression off: too slow for scrubbing)
    config = uvicorn.Config(app, host=host, port=port, log_level=args.log_level,
                            timeout_graceful_shutdown=5, ws_per_message_deflate=False)
    server = uvicorn.Server(config)
    url = f"http://{host}:{port}"
    from app.local_workers import LocalWorkers

    local = LocalWorkers(args.workers, url, worker_secret or "",
                         max_restarts=settings.worker_restarts, token_env=TOKEN_ENV)

    def start_side_processes() -> None:
        while not server.started and not server.should_exit:
            time.sleep(0.05)
        if server.should_exit:
            return
        print(f"TaskNPoint Studio API on {url}/api/v1 (docs at {url}/docs)", flush=True)
        print(f"admin token in {admin_path.resolve()}", flush=True)
        if args.workers:
            local.start()
            print(f"{args.workers} local worker(s) started (restarted if they die)",
                  flush=True)
        if not args.no_viewer:
            start_viewer(settings, app, url, admin_secret)

    def on_exit_signal(signum: int, _frame: object) -> None:
        # uvicorn restores this handler and re-raises the signal after its shutdown; exiting
        # through SystemExit runs the cleanup below (stop the local workers)
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_exit_signal)
    threading.Thread(target=start_side_processes, daemon=True).start()
    try:
        server.run()
    finally:
        local.stop()
    return 0


def install_examples(db, settings) -> None:  # type: ignore[no-untyped-def]
    """Store the bundled example motions and skills when the library is empty."""
    from app.services.examples import install_examples as install
    from storage.blobs import BlobStore

    try:
        with db.session() as s:
            created = install(s, BlobStore(settings.blob_dir))
        if created:
            print(f"installed {len(created)} example skills", flush=True)
    except Exception as exc:  # the studio still serves without the examples
        logging.getLogger("studio").exception("example library not installed: %s", exc)


def start_viewer(settings, app, url: str, admin_secret: str) -> None:  # type: ignore[no-untyped-def]
    """Start the viser studio on 127.0.0.1:settings.viewer_port (reached only through the API's
    /studio relay) and print the studio's address with a one-time login link."""
    from app.viewer.app import start_viewer as viewer_start

    access = app.state.studio_access
    try:
        # the API's own Database: one engine (and one set of SQLite locks) per process
        viewer_start("127.0.0.1", settings.viewer_port, app.state.studio.db.session,
                     settings, access)
    except Exception as exc:  # the API keeps serving without the viewer
        logging.getLogger("studio").exception("viewer failed to start: %s", exc)
        return
    print(f"studio on {url}/studio/ (sign in with a coach, viewer or admin token)", flush=True)
    try:
        code = access.issue_code(access.principal_for_token(admin_secret))
        print(f"one-time login link (admin, 10 min): {url}/studio/login?code={code}",
              flush=True)
    except Exception as exc:
        logging.getLogger("studio").warning("no login link: %s", exc)


# --- open ----------------------------------------------------------------------------------

def cmd_open(args: argparse.Namespace) -> int:
    """Print a one-time login link to the studio (and open it in a browser when possible)."""
    import httpx

    from app.http_client import admin_token_path, find_token, problem_of, tls_verify

    token = find_token(args.token)
    if not token:
        print(f"studio open: a token is needed (--token, ${TOKEN_ENV}, or the admin-token "
              f"file of `studio serve`: {admin_token_path()})", file=sys.stderr)
        return 2
    server = args.server.rstrip("/")
    try:
        r = httpx.post(f"{server}/studio/links", headers={"Authorization": f"Bearer {token}"},
                       timeout=30, verify=tls_verify(server))
    except httpx.HTTPError as exc:
        print(f"studio open: cannot reach {server}: {exc}", file=sys.stderr)
        return 1
    if r.status_code != 201:
        print(f"studio open: {r.status_code} {problem_of(r)[0]}", file=sys.stderr)
        return 1
    link = r.json()
    print(link["url"])
    print(f"(one-time login link for a {link['role']} token; it expires in "
          f"{link['expires_in_s'] / 60:g} min)", file=sys.stderr)
    if not args.no_browser:
        import webbrowser

        try:
            webbrowser.open(link["url"])
        except Exception:  # no browser here: the printed link is enough
            pass
    return 0


# --- worker --------------------------------------------------------------------------------

def cmd_worker(args: argparse.Namespace) -> int:
    from app.settings import get_settings
    from worker.loop import Worker, WorkerConfig
    from worker.resources import ResourceError, advertised, detect

    token = args.token or os.environ.get(TOKEN_ENV)
    if not token:
        print("studio worker: a worker token is needed (--token or STUDIO_TOKEN)",
              file=sys.stderr)
        return 2
    try:
        backends = ([b for b in args.backends.split(",") if b]
                    if args.backends is not None else None)
        resources = advertised(detect(), cpus=args.cpus, gpus=args.gpus, device=args.device,
                               backends=backends)
    except ResourceError as exc:
        print(f"studio worker: {exc}", file=sys.stderr)
        return 2
    cfg = WorkerConfig(server=args.server, token=token,
                       kinds=[k for k in (args.kinds or "").split(",") if k] or None,
                       concurrency=args.concurrency,
                       extra_modules=get_settings().extra_modules,
                       claim_wait_s=args.claim_wait, max_jobs=args.max_jobs,
                       resources=resources)
    if args.name:
        cfg.name = args.name
    if args.workdir:
        cfg.workdir = Path(args.workdir)
    try:
        w = Worker(cfg)
    except ValueError as exc:
        print(f"studio worker: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, _frame: object) -> None:
        w.stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.parent_pid:
        watch_parent(args.parent_pid, w.stop)
    from worker.context import ServerError

    try:
        w.run()
    except ServerError as exc:
        print(f"studio worker: {exc}", file=sys.stderr)
        return 1
    return 0


def watch_parent(pid: int, stop: threading.Event) -> None:
    """Stop when the process that started us is gone (a local worker of `studio serve`
    must not outlive a server that was killed)."""

    started_by_it = os.getppid() == pid

    def watch() -> None:
        while not stop.is_set():
            try:
                os.kill(pid, 0)
                if started_by_it and os.getppid() != pid:  # it died; we were re-parented
                    raise ProcessLookupError
            except ProcessLookupError:
                logging.getLogger("studio.worker").warning("parent %s is gone; stopping", pid)
                stop.set()
                return
            except PermissionError:
                pass
            time.sleep(1.0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


# --- token ---------------------------------------------------------------------------------

def _database():  # type: ignore[no-untyped-def]
    from app.db import Database
    from app.settings import get_settings
    from storage.migrate import upgrade

    settings = get_settings()
    settings.data_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    db = Database(settings.db_url)
    upgrade(db.engine)
    return db


def cmd_token_create(args: argparse.Namespace) -> int:
    from app.errors import ApiError
    from app.services import tokens

    db = _database()
    try:
        with db.session() as s:
            row, secret = tokens.create_token(s, args.role, args.name)
            token_id = row.id
    except ApiError as exc:
        print(f"studio token create: {exc.detail}", file=sys.stderr)
        return 2
    print(secret)
    print(f"(token {token_id}, role {args.role}; shown once, the database keeps only a hash)",
          file=sys.stderr)
    return 0


def cmd_token_list(args: argparse.Namespace) -> int:
    from app.services import tokens

    db = _database()
    with db.session() as s:
        for row in tokens.list_tokens(s):
            d = tokens.token_to_dict(row)
            state = f"revoked {d['revoked_at']}" if d["revoked_at"] else "active"
            print(f"{d['id']:>4}  {d['role']:<7} {d['prefix']}...  {state:<30} {d['name']}")
    return 0


def cmd_token_revoke(args: argparse.Namespace) -> int:
    from app.errors import ApiError
    from app.services import tokens

    db = _database()
    try:
        with db.session() as s:
            tokens.revoke(s, args.id)
    except ApiError as exc:
        print(f"studio token revoke: {exc.detail}", file=sys.stderr)
        return 1
    print(f"token {args.id} revoked")
    return 0


# --- parser --------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="studio", description="TaskNPoint Studio")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="run the API (+ local workers and the viewer)",
                       description="Serve the studio: API on 127.0.0.1:8000, SQLite and blobs "
                       "in STUDIO_DATA_DIR (default ./studio-data), one local worker.")
    s.add_argument("--host", default=None, help="the API's (and studio's) bind address "
                   "(default 127.0.0.1; the viser server always binds 127.0.0.1)")
    s.add_argument("--port", type=int, default=None, help="API port (default 8000)")
    s.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    s.add_argument("--no-viewer", action="store_true", help="do not start the viewer")
    s.add_argument("--no-examples", action="store_true",
                   help="do not install the example library into an empty database")
    s.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug"])
    s.set_defaults(func=cmd_serve)

    o = sub.add_parser("open", help="print (and open) a one-time login link to the studio",
                       description="Ask the server for a one-time login link (10 minutes, one "
                       "use) for a coach, viewer or admin token, print it and open it in a "
                       "browser when one is available.")
    o.add_argument("--server", default="http://127.0.0.1:8000", help="server base URL")
    o.add_argument("--token", default=None,
                   help=f"token (default ${TOKEN_ENV}, else STUDIO_DATA_DIR/admin-token)")
    o.add_argument("--no-browser", action="store_true", help="only print the link")
    o.set_defaults(func=cmd_open)

    w = sub.add_parser("worker", help="run a worker that claims jobs from a server",
                       description="Claim jobs over HTTP and run each in a child process.")
    w.add_argument("--server", default="http://127.0.0.1:8000", help="server base URL")
    w.add_argument("--token", default=None, help=f"worker token (default ${TOKEN_ENV})")
    w.add_argument("--kinds", default=None, help="comma-separated job kinds (default: all)")
    w.add_argument("--concurrency", type=int, default=1, help="jobs run at once (default 1)")
    w.add_argument("--name", default=None, help="worker name (default host-pid)")
    w.add_argument("--workdir", default=None,
                   help="root of the job folders (default $TMPDIR/studio-worker-<uid>); the "
                   "folders of killed workers there are removed at start")
    w.add_argument("--cpus", type=int, default=None,
                   help="CPU cores to advertise (default: all this process may use)")
    w.add_argument("--gpus", type=int, default=None,
                   help="advertise the first N CUDA devices (default: all; 0: none, the "
                   "worker then claims no cuda job)")
    w.add_argument("--device", choices=["cpu", "cuda"], default=None,
                   help="cpu: advertise no GPU; cuda: refuse to start without one")
    w.add_argument("--backends", default=None,
                   help="comma-separated physics backends to advertise, among those "
                   "available (mujoco; mjwarp where mujoco_warp imports and a GPU exists)")
    w.add_argument("--claim-wait", type=float, default=5.0, help="long-poll seconds")
    w.add_argument("--max-jobs", type=int, default=None, help="exit after this many jobs")
    w.add_argument("--parent-pid", type=int, default=None,
                   help="stop when this process exits (used by studio serve)")
    w.set_defaults(func=cmd_worker)

    t = sub.add_parser("token", help="manage API tokens (direct database access)")
    tsub = t.add_subparsers(dest="token_command", required=True)
    tc = tsub.add_parser("create", help="create a token and print it once")
    tc.add_argument("--role", required=True, choices=["coach", "viewer", "worker", "admin"])
    tc.add_argument("--name", default=None)
    tc.set_defaults(func=cmd_token_create)
    tl = tsub.add_parser("list", help="list tokens (never their secrets)")
    tl.set_defaults(func=cmd_token_list)
    tr = tsub.add_parser("revoke", help="revoke a token by id")
    tr.add_argument("id", type=int)
    tr.set_defaults(func=cmd_token_revoke)

    # REST-calling commands, each in its own module
    from app import cli_evaluate, cli_export, cli_import, cli_tensorboard, cli_train

    cli_import.add_parser(sub)
    cli_train.add_parser(sub)
    cli_evaluate.add_parser(sub)
    cli_export.add_parser(sub)
    cli_tensorboard.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    for noisy in ("alembic", "httpx"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
