"""The commands that run a rig: `hasten launch`, `actor`, `router`, `reset`, `view`, `doctor`, `keys`."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from core.config import ACTOR_KINDS
from core.tasks import TASKS
from tools.cli.common import add_router_port_option, config_overrides, print_json, stdout_to_stderr, with_router_port


def _passthrough(args: argparse.Namespace) -> list[str]:
    """The overrides again, as arguments for the actor processes."""
    extra = ["--task", args.task] if getattr(args, "task", None) else []
    for item in getattr(args, "set", None) or []:
        extra += ["--set", item]
    return extra


def cmd_launch(args: argparse.Namespace) -> int:
    from actors.recorder import session_path
    from actors.supervisor import Supervisor, new_session_id
    from core.config import load_config

    args = with_router_port(args)
    started = time.time()
    config = load_config(args.config, config_overrides(args), host=args.host)
    session = args.session or new_session_id(config.rig.out_dir)
    with stdout_to_stderr(args.json):  # the actors' own output
        code = Supervisor(config, args.host, session, _passthrough(args)).run()
    recorders = [a for a in config.actors_on(args.host) if a.kind == "recorder"]
    path = None
    if recorders:
        path = Path(recorders[0].params.path) if recorders[0].params.path else session_path(config.rig.out_dir, session)
    if args.json:
        from tools.cli.inspect_mcap import inspect_report

        written = path is not None and path.exists()
        summary = {"session": session, "exit_code": code, "recording": str(path) if path else None, "written": written}
        summary["inspect"] = inspect_report(path) if written else None
        print_json(summary)
    elif path is not None:
        print(f"session {session}: {path}" + ("" if path.exists() else " (not written)"))
        if path.exists() and not args.quiet:
            from tools.cli.recording import cmd_inspect

            cmd_inspect(argparse.Namespace(file=str(path), json=False))
    if not args.json and not args.quiet:
        _show_refinements(config, args.host, session, started)
    return code


def _show_refinements(config, host: str | None, session: str, since: float) -> None:
    """After a refinement rig: the tables and plots of what it wrote since `since` (the actors draw nothing)."""
    from actors.producer import newest_session

    for actor in config.actors_on(host):
        if actor.kind != "scheduler":
            continue
        p = actor.params
        try:
            demo = Path(p.session) if p.session else newest_session(config.rig.out_dir, config.rig.task, exclude=session)
        except FileNotFoundError:
            continue
        out = Path(p.out) if p.out else demo.parent / config.rig.task
        results = out / "results.json"
        if not results.exists() or results.stat().st_mtime < since:
            continue
        from tools.cli.plots import write_plots

        write_plots(out)
        print((out / "table.md").read_text())
        print(f"{actor.name}: results, references and plots in {out}/")


def cmd_actor(args: argparse.Namespace) -> int:
    import importlib

    from core.config import check_paths, load_config

    config = load_config(args.config, config_overrides(args), paths=False)
    if args.name not in config.actors:
        raise ValueError(f"{args.config}: no actor named {args.name!r} (have: {', '.join(config.actors)})")
    check_paths(config, [args.name])  # the files it reads must exist here, where it runs
    module, cls = ACTOR_KINDS[config.actors[args.name].kind].entry.split(":")
    actor = getattr(importlib.import_module(module), cls)(args.name, config, args.session or "", args.launch or "")
    return actor.main()


def cmd_router(args: argparse.Namespace) -> int:
    from actors.router import run_router
    from core.config import load_config

    config = load_config(args.config, host=args.host, paths=False)
    if args.host not in config.hosts:
        raise ValueError(f"{args.config}: no host named {args.host!r} in [hosts] (have: {', '.join(config.hosts) or 'none'})")
    from core.config import check_key_files

    check_key_files(config, args.host)
    return run_router(config, args.host)


def operator_call(
    config, operator: str, host: str | None, actor: str | None, verb: str, request: dict | None, timeout_s: float
) -> tuple[str, Any]:
    """Call `actor`'s RPC `verb` (None: the config's scheduler) as `operator`, with the operator's
    own credentials: ("ok", reply), ("refused", the actor's error) or ("no_reply", None). The
    session, just opened, first waits until it knows the actor's queryable (Zenoh's matching status;
    a query sent at once, in peer mode, reached none)."""
    import contextlib

    import msgpack

    from actors.runtime import open_session, wait_until
    from core.keys import RigKeys
    from core.network import Identity

    if actor is None:
        actor = next((a.name for a in config.actors.values() if a.kind == "scheduler"), None)
        if actor is None:
            raise ValueError(f"{config.path}: no scheduler actor to {verb}")
    key = RigKeys(config.rig.namespace).rpc(actor, verb)
    session = open_session(config, Identity("operator", operator), host)
    try:
        querier = session.declare_querier(key)
        with contextlib.suppress(TimeoutError):  # asked anyway after the timeout: no reply says so
            wait_until(lambda: querier.matching_status.matching, f"nothing answers {key}", timeout_s)
        querier.undeclare()
        payload = None if request is None else msgpack.packb(request)
        replies = list(session.get(key, payload=payload, timeout=timeout_s))
    finally:
        session.close()
    if not replies:
        return "no_reply", None
    if replies[0].ok is None:
        return "refused", msgpack.unpackb(replies[0].err.payload.to_bytes())
    return "ok", msgpack.unpackb(replies[0].ok.payload.to_bytes())


def operator_rpc(args: argparse.Namespace, actor: str | None, verb: str, request: dict | None, no_reply: str) -> dict | None:
    """`operator_call` as the operator `--as` names, on the config and host of `args`: the reply, or
    None after printing why there was none (`no_reply`) or what the actor refused."""
    from core.config import load_config

    config = load_config(args.config, config_overrides(with_router_port(args)), paths=False)
    host = args.host or (next(iter(config.hosts)) if len(config.hosts) == 1 else None)
    outcome, detail = operator_call(config, args.operator, host, actor, verb, request, args.timeout)
    if outcome == "no_reply":
        print(no_reply)
        return None
    if outcome == "refused":
        print(f"refused: {detail}")
        return None
    return detail


def cmd_reset(args: argparse.Namespace) -> int:
    """An operator clears the follower's protective stop, with the operator's own credentials."""
    why = "no reply: the follower is not running, or this identity may not reset (see the router's log)"
    reply = operator_rpc(args, "follower", "reset", None, why)
    if reply is None:
        return 1
    print("protective stop cleared" if reply.get("cleared") else "no protective stop was active: nothing changed")
    return 0


def cmd_confirm(args: argparse.Namespace) -> int:
    """An operator tells a waiting scheduler to go on (and, after a playback, what its outcome was)."""
    request: dict = {"operator": args.operator}
    if args.erased is not None:
        request["erased_fraction"] = args.erased
    if args.inserted is not None:
        request["inserted"] = args.inserted == "yes"
    why = "no reply: no scheduler waits for an operator (confirm off?), or this identity may not confirm (the router's log)"
    reply = operator_rpc(args, None, "confirm", request, why)
    if reply is None:
        return 1
    print(f"confirmed: {reply.get('playback')} ({reply.get('confirmed')})")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    """A read-only live view of a running rig over Foxglove's WebSocket protocol (tools/view/live.py)."""
    from core.config import load_config
    from tools.view.live import run_view

    config = load_config(args.config, config_overrides(with_router_port(args)), paths=False)
    host = args.host or (next(iter(config.hosts)) if len(config.hosts) == 1 else None)
    page_port = args.page_port if args.page else None
    confirm = None
    if args.operator is not None:
        if not args.page:
            raise ValueError("--operator: the operator's keys are on the page: add --page")
        if config.zenoh.security == "mtls" and args.operator not in config.zenoh.operators:
            have = ", ".join(config.zenoh.operators) or "none"
            raise ValueError(f"{args.config}: --operator {args.operator!r} is not one of [zenoh] operators (have: {have})")

        def confirm(request: dict) -> tuple[str, Any]:
            return operator_call(config, args.operator, host, None, "confirm", {"operator": args.operator, **request}, 5.0)

    return run_view(
        config,
        host=host,
        ws_host=args.bind,
        port=args.port,
        viewer=args.viewer,
        rate_hz=args.rate,
        page_port=page_port,
        confirm=confirm,
        operator=args.operator,
    )


def cmd_doctor(args: argparse.Namespace) -> int:
    """Before a session on hardware: robot, controller, F/T, joints, leader bus, calibration, Zenoh, clocks."""
    from tools.lab.doctor import main as doctor_main

    return doctor_main(args.config, args.host, args.json)


def add_parsers(sub: argparse._SubParsersAction, json_help: str) -> None:
    launch = sub.add_parser("launch", help="start the actors a supervisor config assigns to this host")
    launch.add_argument("config")
    launch.add_argument("--host", help="only the actors with this host (default: all)")
    launch.add_argument("--task", choices=TASKS, help="override rig.task")
    launch.add_argument("--session", help="session id (default: a timestamp)")
    launch.add_argument("--quiet", action="store_true", help="do not print the recording's summary at the end")
    launch.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help='override a config value (TOML), e.g. rig.task="peg-in-hole"'
    )
    launch.add_argument("--json", action="store_true", help=json_help + " (a summary when the rig stops)")
    add_router_port_option(launch, starts_rig=True)
    launch.set_defaults(func=cmd_launch)

    actor = sub.add_parser("actor", help="run one actor of a config in this process")
    actor.add_argument("name")
    actor.add_argument("--config", required=True)
    actor.add_argument("--task", choices=TASKS, help="override rig.task")
    actor.add_argument("--session", help="session id (recorder: runs/<id>/session.mcap)")
    actor.add_argument("--launch", help="the supervisor run this actor belongs to (a restarted recorder continues its recording)")
    actor.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value (TOML)")
    actor.set_defaults(func=cmd_actor)

    router = sub.add_parser("router", help="run one host's Zenoh router of a config with [hosts] (the supervisor does)")
    router.add_argument("--config", required=True)
    router.add_argument("--host", required=True)
    router.set_defaults(func=cmd_router)

    reset = sub.add_parser("reset", help="clear the follower's protective stop, as a named operator")
    reset.add_argument("--config", required=True)
    reset.add_argument("--as", dest="operator", required=True, metavar="OPERATOR", help="one of [zenoh] operators")
    reset.add_argument("--host", help="the host this runs on (its router is used; default: the only host)")
    reset.add_argument("--timeout", type=float, default=5.0)
    add_router_port_option(reset, starts_rig=False)
    reset.set_defaults(func=cmd_reset)

    confirm = sub.add_parser("confirm", help="tell a waiting scheduler to go on (actors.scheduler.confirm), as a named operator")
    confirm.add_argument("--config", required=True)
    confirm.add_argument("--as", dest="operator", required=True, metavar="OPERATOR", help="one of [zenoh] operators")
    outcome = confirm.add_mutually_exclusive_group()
    outcome.add_argument("--erased", type=float, metavar="F", help="after a playback: the erased fraction seen, 0..1")
    outcome.add_argument("--inserted", choices=("yes", "no"), help="after a playback: whether the peg went in")
    confirm.add_argument("--host", help="the host this runs on (its router is used; default: the only host)")
    confirm.add_argument("--timeout", type=float, default=5.0)
    add_router_port_option(confirm, starts_rig=False)
    confirm.set_defaults(func=cmd_confirm)

    view = sub.add_parser("view", help="a read-only live view of a running rig for Foxglove (its WebSocket protocol)")
    view.add_argument("--config", required=True)
    view.add_argument("--host", help="the host this runs on, on a rig with [hosts] (its router is used; default: the only host)")
    view.add_argument("--port", type=int, default=8765, help="the WebSocket port (default 8765)")
    view.add_argument("--bind", default="127.0.0.1", help="the address the WebSocket server listens on (default 127.0.0.1)")
    view.add_argument("--as", dest="viewer", metavar="VIEWER", help="one of [zenoh] viewers (mtls; default: the only one)")
    view.add_argument("--rate", type=float, default=50.0, help="most follower transforms/poses per second (default 50)")
    view.add_argument("--page", action="store_true", help="also serve a live browser page, for people without Foxglove")
    view.add_argument("--page-port", type=int, default=8080, help="the page's HTTP port, on --bind (default 8080)")
    view.add_argument(
        "--operator",
        metavar="NAME",
        help="with --page: the page's keys (r ready, i/n inserted, e erased) confirm a waiting scheduler as this operator",
    )
    add_router_port_option(view, starts_rig=False)
    view.set_defaults(func=cmd_view)

    doctor = sub.add_parser("doctor", help="before a session on hardware: what this machine reaches, and what is wrong")
    doctor.add_argument("--config", required=True)
    doctor.add_argument("--host", help="the host this runs on: its actors and its router (default: every actor, every host)")
    doctor.add_argument("--json", action="store_true", help=json_help)
    doctor.set_defaults(func=cmd_doctor)

    from tools.lab.keys import add_parser as add_keys_parser

    add_keys_parser(sub)
