"""``teleop-console``: the composition root, the one module that imports both server and webui.

``teleop-console serve [--scene NAME] [--host 127.0.0.1] [--ui-port 8080] [--replay-port 8081] [--api-port 8000]
[--clock realtime|fast|lockstep] [--headless] [--rendering full|fast] [--token T] [--seed N] [--max-sessions N]
[--idle-timeout-s S] [--stop-on-stdin-eof]`` creates the session
``default`` and serves the API (uvicorn) and, unless ``--headless``, the viser page and the
replay page (``webui.replay_page``).
Binding to anything but loopback needs a token (``--token`` or ``TELEOP_CONSOLE_TOKEN``).
A supervisor that starts the console as a child (the study harness, ``study/console.py``) passes
``--stop-on-stdin-eof`` and holds the console's stdin: when the supervisor ends, even by
``kill -9``, the pipe closes and the console stops (SIGINT, SIGKILL ``STDIN_EOF_GRACE_S`` later).
``teleop-console export TRIAL_ID|--dataset NAME [--version N] --format parquet|csv|mcap -o PATH
[--rate-hz R] [--data-dir DIR]`` exports a trial or a dataset (``records.export``);
``teleop-console prune --before DATE [--data-dir DIR]`` deletes the ended trials that started
before DATE; ``teleop-console operators delete NAME_OR_ID [--data-dir DIR]`` deletes an operator
and their trials. These work on the data directory's store (default
``records.store.default_data_dir()``) and start no console; a bad argument, an unknown trial,
dataset or operator exits with 2 and a one-line message.
``python -m server.cli`` is the same as the ``teleop-console`` script.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import os
import sqlite3
import sys
from pathlib import Path
from typing import Any

import scenes
from server.loop import CLOCKS
from server.sessions import IDLE_TIMEOUT_S, SESSIONS_PER_CORE, SessionManager, default_max_sessions
from webui.rendering import RENDERINGS

STDIN_EOF_GRACE_S = 30.0  # --stop-on-stdin-eof: SIGINT at EOF, SIGKILL this long after


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop-console", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="start the API and the page on one session 'default'")
    s.add_argument("--scene", default="romans_cell", help=f"scene name ({', '.join(scenes.names())})")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--ui-port", type=int, default=8080)
    s.add_argument("--replay-port", type=int, default=8081, help="the replay page's port")
    s.add_argument("--api-port", type=int, default=8000)
    s.add_argument("--clock", default="realtime", choices=CLOCKS)
    s.add_argument("--seed", type=int, default=0, help="object layout seed (0: the authored layout)")
    s.add_argument("--headless", action="store_true", help="no viser page, API only")
    s.add_argument(
        "--rendering",
        default="full",
        choices=RENDERINGS,
        help="the page's lighting: full (shadows, environment map) or fast (for browsers without a GPU); "
        "each tab can switch in its View folder",
    )
    s.add_argument("--token", default=None, help="access token (env TELEOP_CONSOLE_TOKEN)")
    s.add_argument(
        "--data-dir",
        type=Path,
        default=None,
        help="the trial store: database and records (default $TELEOP_CONSOLE_DATA, else "
        "$XDG_DATA_HOME/teleop-console or ~/.local/share/teleop-console)",
    )
    s.add_argument("--mode", default="teleop", help="initial mode (teleop, guided, fixed, ...)")
    s.add_argument(
        "--no-scan", action="store_true", help="do not scan the cell at start (a guided/fixed mode scans when chosen)"
    )
    s.add_argument(
        "--max-sessions",
        type=int,
        default=None,
        help=f"most sessions at once (default {SESSIONS_PER_CORE} per core: {default_max_sessions()} here)",
    )
    s.add_argument(
        "--idle-timeout-s",
        type=float,
        default=IDLE_TIMEOUT_S,
        help="close a session (not 'default') with no client for this long; its trial ends as abandoned",
    )
    s.add_argument(
        "--stop-on-stdin-eof",
        action="store_true",
        help="stop when standard input closes (a supervising process that holds the pipe ends)",
    )
    sub.add_parser("scenes", help="list the scenes")
    _add_records_commands(sub)
    return p


def _iso_date(value: str) -> float:
    """An ISO date or time (UTC if it names no zone) → unix seconds."""
    try:
        d = dt.datetime.fromisoformat(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not an ISO date or time (e.g. 2026-12-17T10:00:00Z)") from None
    return (d if d.tzinfo is not None else d.replace(tzinfo=dt.UTC)).timestamp()


def _add_records_commands(sub: Any) -> None:
    from records.export import FORMATS

    data_dir = {
        "type": Path,
        "default": None,
        "help": "the data directory (default: the user's, or TELEOP_CONSOLE_DATA)",
    }
    e = sub.add_parser("export", help="export a trial or a dataset to Parquet, CSV or MCAP (records/export.py)")
    e.add_argument("trial_id", nargs="?", default=None, help="the trial to export (or --dataset)")
    e.add_argument("--dataset", default=None, help="export every trial of this dataset")
    e.add_argument("--version", type=int, default=None, help="the dataset's version (default: the latest)")
    e.add_argument("--format", required=True, choices=FORMATS, dest="fmt")
    e.add_argument("-o", "--output", required=True, type=Path, help="the file (.zip: one zip of the tables)")
    e.add_argument("--rate-hz", type=float, default=None, help="MCAP: messages per second (default: every tick)")
    e.add_argument("--data-dir", **data_dir)
    pr = sub.add_parser("prune", help="delete the ended trials that started before a date")
    pr.add_argument("--before", required=True, type=_iso_date, help="ISO date or time (UTC unless it names a zone)")
    pr.add_argument("--data-dir", **data_dir)
    pg = sub.add_parser("progress", help="an operator's progress on an exercise: a CSV table and a PNG plot")
    pg.add_argument("operator", help="the operator's name or id")
    pg.add_argument("--exercise", required=True, help="the exercise's name")
    pg.add_argument("--csv", type=Path, default=None, help="write the table here (default: print it)")
    pg.add_argument("--png", type=Path, default=None, help="write the learning curves here")
    pg.add_argument("--data-dir", **data_dir)
    rx = sub.add_parser(
        "reexecute",
        help="re-execute a trial from its record in a lockstep cell; compare the states (exit 1 if they differ)",
    )
    rx.add_argument("trial_id")
    rx.add_argument("--json", action="store_true", help="print the report as JSON")
    rx.add_argument("--data-dir", **data_dir)
    ops = sub.add_parser("operators", help="manage operators").add_subparsers(dest="operators_command", required=True)
    d = ops.add_parser("delete", help="delete an operator and all their trials")
    d.add_argument("name_or_id")
    d.add_argument("--data-dir", **data_dir)


def records_command(args: argparse.Namespace) -> int:
    """``export``, ``prune``, ``progress``, ``reexecute``, ``operators delete``: on the data directory's
    store, no console started."""
    from records import export
    from records.errors import BadQuery, RecordError, UnknownDataset, UnknownExercise, UnknownOperator, UnknownTrial
    from records.store import open_store
    from server.errors import BadMessage
    from server.reexecute import ReexecutionFailed

    try:
        store = open_store(args.data_dir)
        if args.command == "export":
            paths = export.export_selection(
                store,
                args.fmt,
                args.output,
                trial_id=args.trial_id,
                dataset=args.dataset,
                version=args.version,
                rate_hz=args.rate_hz,
            )
            for path in paths:
                print(path)
        elif args.command == "progress":
            from server import training

            prog = training.progress(store, args.operator, args.exercise)
            table = training.progress_csv(prog)
            if args.csv is None:
                print(table, end="")
            else:
                args.csv.write_text(table, encoding="utf-8")
                print(args.csv)
            if args.png is not None:
                training.progress_png(prog, args.png)
                print(args.png)
        elif args.command == "reexecute":
            from server.reexecute import reexecute

            trial = store.get_trial(args.trial_id)
            rep = reexecute(Path(trial["record_path"]))
            if args.json:
                print(json.dumps(rep.to_json()))
            else:
                verdict = "identical" if rep.identical else f"DIFFERENT from tick {rep.first_divergence}"
                print(
                    f"trial {rep.trial_id} ({rep.clock}): {rep.ticks} ticks in {rep.segments} segment(s) re-executed "
                    f"from {rep.commands} commands and {rep.job_results} slow-work results: {verdict} "
                    f"(max |diff| {rep.max_abs_diff:g}; ended {rep.end_reason!r}, "
                    f"re-executed {rep.reexecuted_end_reason!r})"
                )
            return 0 if rep.identical else 1
        elif args.command == "prune":
            n = store.prune(args.before)
            when = dt.datetime.fromtimestamp(args.before, dt.UTC).isoformat()
            print(f"teleop-console: deleted {n} trial{'s' if n != 1 else ''} that started before {when}")
        else:
            out = store.delete_operator(args.name_or_id)
            print(f"teleop-console: deleted operator {out['operator']['name']} and {out['deleted_trials']} trials")
    except (BadQuery, UnknownTrial, UnknownDataset, UnknownOperator, UnknownExercise) as e:
        print(f"teleop-console: {e.message}", file=sys.stderr)
        return 2
    except BadMessage as e:  # a stored exercise that no longer reads
        print(f"teleop-console: {e}", file=sys.stderr)
        return 2
    except RecordError as e:
        print(f"teleop-console: {e.message}", file=sys.stderr)
        return 1
    except ReexecutionFailed as e:
        print(f"teleop-console: {e}", file=sys.stderr)
        return 2
    return 0


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app
    from server.errors import ConsoleError
    from server.identity import TOKEN_ENV, require_token_for_host

    if args.stop_on_stdin_eof:
        stop_on_stdin_eof()
    if args.scene not in scenes.names():
        print(f"teleop-console: unknown scene {args.scene!r}; scenes: {', '.join(scenes.names())}", file=sys.stderr)
        return 2
    try:
        token = require_token_for_host(args.host, args.token or os.environ.get(TOKEN_ENV))
    except ConsoleError as e:
        print(f"teleop-console: {e.message}", file=sys.stderr)
        return 2
    if args.max_sessions is not None and args.max_sessions < 1:
        print("teleop-console: --max-sessions must be at least 1", file=sys.stderr)
        return 2
    if not args.idle_timeout_s > 0:
        print("teleop-console: --idle-timeout-s must be > 0", file=sys.stderr)
        return 2
    from records.errors import RecordError

    try:
        manager = SessionManager(
            data_dir=args.data_dir, max_sessions=args.max_sessions, idle_timeout_s=args.idle_timeout_s
        )
    except (RecordError, OSError, sqlite3.Error) as e:
        print(f"teleop-console: the trial store: {e}", file=sys.stderr)
        return 2
    if manager.store.recovered:
        n = len(manager.store.recovered)
        print(f"teleop-console: recovered {n} trial(s) a stopped console left recording (interrupted)", flush=True)
    try:
        session = manager.create(args.scene, args.clock, args.seed, session_id="default", mode=args.mode)
    except ConsoleError as e:
        print(f"teleop-console: {e.message}", file=sys.stderr)
        return 2
    if not args.no_scan:
        _scan_with_progress(session)
    ui = replay_ui = None
    host_shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    if not args.headless:
        from server.training import Desk
        from webui.console import ConsoleUI
        from webui.replay_page import ReplayUI

        desk = Desk(manager.store, manager.list)
        replay_ui = ReplayUI(
            desk, session.scene, host=args.host, port=args.replay_port, token=token, rendering=args.rendering
        )
        ui = ConsoleUI(
            session,
            host=args.host,
            port=args.ui_port,
            token=token,
            rendering=args.rendering,
            training=desk,
            replay_url=f"http://{host_shown}:{args.replay_port}/",
            sessions=manager,
        )
    app = create_app(manager, token=token)
    config = uvicorn.Config(app, host=args.host, port=args.api_port, log_level="warning", ws="websockets-sansio")
    server = uvicorn.Server(config)
    if ui is not None and replay_ui is not None:
        ui.start()
        replay_ui.start()
        hint = "  (the page asks for the token)" if token else ""
        print(f"teleop-console: page  http://{host_shown}:{args.ui_port}/{hint}", flush=True)
        print(f"teleop-console: replay http://{host_shown}:{args.replay_port}/", flush=True)
    print(f"teleop-console: API   http://{host_shown}:{args.api_port}/  (websocket /ws/default)", flush=True)
    print(f"teleop-console: trials recorded in {manager.store.data_dir}", flush=True)
    print(f"teleop-console: session 'default', scene {args.scene}, clock {args.clock}. Ctrl-C stops.", flush=True)
    try:
        server.run()
    except KeyboardInterrupt:
        pass  # uvicorn re-raises the SIGINT it handled after its graceful shutdown
    finally:
        if ui is not None:
            ui.stop()
        if replay_ui is not None:
            replay_ui.stop()
        manager.stop()
    return 0


def stop_on_stdin_eof(grace_s: float = STDIN_EOF_GRACE_S) -> None:
    """Stop this process when its standard input reaches end of file (call from the main thread).

    A thread reads stdin until EOF, then sends SIGINT (the graceful stop of ``serve``) and, if the
    process still runs ``grace_s`` later, SIGKILL (the cells and workers die with the console,
    ``server/procs.py``). SIGINT is given its default handler first: a child of a background job
    inherits it ignored.
    """
    import signal
    import threading
    import time

    signal.signal(signal.SIGINT, signal.default_int_handler)

    def watch() -> None:
        with contextlib.suppress(OSError, ValueError, AttributeError):  # no stdin at all: as if closed
            while sys.stdin.buffer.read(4096):
                pass
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(grace_s)
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="stdin-eof", daemon=True).start()


def _scan_with_progress(session: Any) -> None:
    """Start the scan (seed 001 §3.1) and print its progress from a thread until it is done."""
    import threading
    import time

    def report() -> None:
        last = ""
        while True:
            st = session.perception_state
            line = f"teleop-console: scan {st.status} {st.progress * 100:3.0f}%  {st.message}"
            if line != last and st.status != "none":
                print(line, flush=True)
                last = line
            if st.status in ("ready", "failed"):
                if st.status == "ready":
                    rep = st.report
                    print(
                        f"teleop-console: scan done in {rep.get('total_s', 0.0):.1f} s "
                        f"({'cache' if rep.get('from_cache') else 'computed'}), {rep.get('n_points', 0)} points",
                        flush=True,
                    )
                return
            time.sleep(0.25)

    session.request_scan()
    threading.Thread(target=report, name="scan-progress", daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "scenes":
        for n in scenes.names():
            print(f"{n}: {scenes.SPECS[n].description}")
        return 0
    if args.command in ("export", "prune", "operators", "progress", "reexecute"):
        return records_command(args)
    return serve(args)


if __name__ == "__main__":
    raise SystemExit(main())
