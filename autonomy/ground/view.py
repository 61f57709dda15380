"""``swarm view``: a live web page of a running swarm, fed from Zenoh, with its controls.

An aiohttp server (:class:`ViewServer`) serves one page (``static/index.html``) and a
websocket. Every ``1 / rate_hz`` seconds it drains the Zenoh listener into the
:class:`~autonomy.ground.picture.SwarmPicture`, builds a snapshot
(:class:`~autonomy.ground.snapshot.SnapshotBuilder`: the belief map, the search area and
no-fly zones, tracks and planned paths, confirmed targets with their 1-sigma, the true
targets of a simulation, coverage and targets-found curves, the agents' table) and sends
it to every open page. The page's Pause / Resume / RTL buttons (per UAV and for all) come
back on the websocket and go to the vehicles over MAVLink, as ``swarm ctl`` sends them
(:func:`autonomy.ground.ctl.command_vehicle`, in a worker thread); every ACK is sent back
to the page; with ``--signing-key`` they are signed. The vehicles are vehicle ``I`` on TCP
``--vehicle-host:--base-port+10I`` (ArduPilot SITL's layout), or each ``--vehicle URL`` in
instance order (vehicles on other hosts: ``swarm sitl --hosts`` passes their addresses).
``GET /snapshot.json`` returns the latest snapshot.

Exit codes: 0 stopped (Ctrl-C), 2 bad flags or the swarm cannot be joined.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import threading
from collections.abc import Callable
from importlib import resources
from typing import Any

from aiohttp import WSMsgType, web

from autonomy.ground.ctl import Target, command_vehicle
from autonomy.ground.listen import GroundListener
from autonomy.ground.picture import SwarmPicture
from autonomy.ground.snapshot import SnapshotBuilder
from protocol.errors import ConfigError, MavlinkError, ProtocolError
from protocol.keys import KeySpace
from protocol.mavlink import load_signing_key
from protocol.mission import load_scenario
from protocol.zenoh_cfg import add_zenoh_arguments, zenoh_config_from_args

HELP = "live web view of a running swarm (belief, area, tracks, targets; pause/resume/RTL)"
log = logging.getLogger("swarm.view")
COMMANDS = ("pause", "resume", "rtl")
Commander = Callable[[str, int | None], list[dict[str, Any]]]


def vehicle_commander(vehicles: list[Target], frame: str, timeout_s: float = 5.0,
                      signing_key: bytes | None = None) -> Commander:
    """A commander for the page's buttons: ``cmd`` to vehicle instance ``uav`` (None: all),
    signed with ``signing_key`` if given."""
    def command(cmd: str, uav: int | None) -> list[dict[str, Any]]:
        out = []
        for t in vehicles:
            if uav is not None and t.instance != uav:
                continue
            try:
                res = command_vehicle(t, cmd, frame, 0.0, timeout_s, signing_key)
            except MavlinkError as exc:
                res = [("connect", f"FAILED ({exc})")]
            out += [{"uav": t.instance, "what": w, "result": r} for w, r in res]
        return out
    return command


class ViewServer:
    """The page, the websocket and the periodic snapshot (see the module docstring)."""

    def __init__(self, listener: GroundListener | None, builder: SnapshotBuilder,
                 commander: Commander, *, rate_hz: float = 2.5) -> None:
        self.listener = listener
        self.picture = SwarmPicture()
        self.builder = builder
        self.commander = commander
        self.period_s = 1.0 / rate_hz
        self.clients: set[web.WebSocketResponse] = set()
        self.snapshot_text = "{}"
        self.snapshots = 0
        self.refused = 0  # malformed page requests
        self.app = web.Application()
        self.app.add_routes([web.get("/", self.index), web.get("/ws", self.ws),
                             web.get("/snapshot.json", self.snapshot)])
        self._runner: web.AppRunner | None = None
        self._pump_task: asyncio.Task[None] | None = None

    async def index(self, _request: web.Request) -> web.Response:
        page = resources.files("autonomy.ground").joinpath("static/index.html").read_text()
        return web.Response(text=page, content_type="text/html")

    async def snapshot(self, _request: web.Request) -> web.Response:
        return web.Response(text=self.snapshot_text, content_type="application/json")

    async def ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self.clients.add(ws)
        await ws.send_str(self.snapshot_text)
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    req = json.loads(msg.data)
                    cmd, uav = req["cmd"], req.get("uav")
                    if cmd not in COMMANDS or not (uav is None or (
                            isinstance(uav, int) and not isinstance(uav, bool))):
                        raise ValueError(f"unknown command {req!r}")
                except (ValueError, KeyError, TypeError) as exc:
                    self.refused += 1
                    log.warning("page request refused: %s", exc)
                    await ws.send_json({"ack": [], "error": str(exc)})
                    continue
                log.info("page asks: %s uav %s", cmd, "all" if uav is None else uav)
                acks = await asyncio.get_running_loop().run_in_executor(
                    None, self.commander, cmd, uav)
                await ws.send_json({"ack": acks, "cmd": cmd, "uav": uav})
        finally:
            self.clients.discard(ws)
        return ws

    def tick(self) -> str:
        """Drain Zenoh and build the snapshot text (the pump's one pass)."""
        if self.listener is not None:
            self.listener.drain(self.picture)
        self.snapshot_text = json.dumps(self.builder.build(self.picture),
                                        separators=(",", ":"))
        self.snapshots += 1
        return self.snapshot_text

    async def _pump(self) -> None:
        loop = asyncio.get_running_loop()
        due = loop.time()
        while True:
            text = self.tick()
            for ws in list(self.clients):
                with contextlib.suppress(ConnectionError, RuntimeError):
                    await ws.send_str(text)
            # on a fixed grid of the period: the rate holds whatever a pass costs
            due = max(due + self.period_s, loop.time())
            await asyncio.sleep(due - loop.time())

    async def start(self, host: str, port: int) -> int:
        """Serve on ``host:port`` (0: a free port); returns the port."""
        self._runner = web.AppRunner(self.app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, host, port)
        await site.start()
        self._pump_task = asyncio.create_task(self._pump())
        server = site._server  # noqa: SLF001 - aiohttp keeps the bound socket here
        if isinstance(server, asyncio.Server) and server.sockets:
            return int(server.sockets[0].getsockname()[1])
        return port

    async def stop(self) -> None:
        if self._pump_task is not None:
            self._pump_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pump_task
        for ws in list(self.clients):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper",
                        help="the mission's scenario (its grid): paper | small | FILE.toml")
    parser.add_argument("--host", default="127.0.0.1", help="serve on [%(default)s]")
    parser.add_argument("--port", type=int, default=8765, help="serve on [%(default)s]")
    parser.add_argument("--rate-hz", type=float, default=2.5,
                        help="snapshots per second to the page [%(default)s]")
    parser.add_argument("--uavs", type=int, default=3, help="vehicles, for the controls [3]")
    parser.add_argument("--base-port", type=int, default=5760,
                        help="vehicle I's GCS port is TCP base+10I [%(default)s]")
    parser.add_argument("--vehicle-host", default="127.0.0.1",
                        help="the vehicles' host, for the controls [%(default)s]")
    parser.add_argument("--vehicle", action="append", default=[], metavar="URL",
                        help="vehicle I's MAVLink URL, in instance order (repeatable; "
                        "instead of --vehicle-host and --base-port)")
    parser.add_argument("--signing-key", metavar="FILE", default=None,
                        help="sign the controls' commands with this MAVLink 2 key")
    parser.add_argument("--frame", choices=("plane", "copter"), default="plane")
    add_zenoh_arguments(parser)


def run(args: argparse.Namespace, *, ready: threading.Event | None = None) -> int:
    try:
        frame = load_scenario(args.scenario).area_frame()
        keys = KeySpace(args.mission)
        zcfg = zenoh_config_from_args(args)
        if not 0.1 <= args.rate_hz <= 50:
            raise ConfigError(f"--rate-hz {args.rate_hz}: must be in [0.1, 50]")
        key = None if args.signing_key is None else load_signing_key(args.signing_key)
    except (ConfigError, ProtocolError) as exc:
        print(f"swarm view: {exc}")
        return 2
    listener = GroundListener(keys, zcfg)
    try:
        listener.open()
    except ProtocolError as exc:
        print(f"swarm view: cannot join the swarm: {exc}")
        return 2
    urls = args.vehicle or [f"tcp:{args.vehicle_host}:{args.base_port + 10 * i}"
                            for i in range(args.uavs)]
    vehicles = [Target(i, i + 1, u) for i, u in enumerate(urls)]
    server = ViewServer(listener, SnapshotBuilder(frame, args.frame),
                        vehicle_commander(vehicles, args.frame, signing_key=key),
                        rate_hz=args.rate_hz)

    async def main() -> None:
        port = await server.start(args.host, args.port)
        print(json.dumps({"ready": True, "view": f"http://{args.host}:{port}/"}), flush=True)
        stop = asyncio.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                asyncio.get_running_loop().add_signal_handler(sig, stop.set)
        if ready is not None:
            ready.set()
        try:
            await stop.wait()
        finally:
            await server.stop()

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        pass
    except OSError as exc:
        print(f"swarm view: cannot serve on {args.host}:{args.port}: {exc}")
        return 2
    finally:
        listener.close()
    return 0
