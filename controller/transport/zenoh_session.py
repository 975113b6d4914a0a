"""Zenoh sessions for the CAN-over-Zenoh bus: options, loopback-only configs, and the auto hub.

Two ways to connect (see ``docs/zenoh.md``):

* **auto** (no ``listen``/``connect``/``router``/``zenoh_config`` given): every process on the
  machine meets at one loopback TCP port (``DEFAULT_PORT``). Each bus first tries to open a *hub*
  (a Zenoh router listening on ``tcp/127.0.0.1:<port>``; only one process can bind it) and, if it
  wins, carries its own frames on that router session; otherwise it opens a *client* session
  connecting to that port. When the bus holding the hub closes, the remaining buses notice that
  their client lost its router and race to bind the port again; the winner hosts the new hub (next
  to its client session, which reconnects to it) and every client reconnects by itself.
* **explicit**: one session built from the given endpoints / mode / router / JSON5 file.

Whatever the way, multicast and gossip scouting are off and listeners bind to 127.0.0.1 unless the
given endpoints or config file say otherwise.
"""

from __future__ import annotations

import json
import logging
import random
import re
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import can
import zenoh

from controller.errors import ConfigError

log = logging.getLogger(__name__)

#: Loopback TCP port of the auto hub (powerctl-specific; Zenoh's own default 7447 stays free).
DEFAULT_PORT = 17447
LOOPBACK_HOST = "127.0.0.1"
MODES = ("peer", "client", "router")

#: Client reconnection back-off after the hub went away (ms).
_RECONNECT_RETRY = "{period_init_ms: 50, period_max_ms: 250, period_increase_factor: 2}"
#: Supervisor: poll period, and how long the hub must be gone before trying to take it over (s).
_SUPERVISE_PERIOD_S = 0.05
_TAKEOVER_GRACE_S = 0.1
_TAKEOVER_JITTER_S = 0.1
_RETRY_PAUSE_S = 0.05

#: Socket buffers of the auto hub's loopback links (bytes). Linux would grow them to megabytes:
#: seconds of frames queued in the kernel behind a slow reader, invisible to ``send(timeout)``,
#: ``flush`` and a stall. 64 KiB (the kernel doubles it) hold a few thousand frames.
_HUB_SOCKET_BUFFER_BYTES = 65536
_HUB_LINK_TUNING = f"#so_sndbuf={_HUB_SOCKET_BUFFER_BYTES};so_rcvbuf={_HUB_SOCKET_BUFFER_BYTES}"

_ENDPOINT_RE = re.compile(r"^[a-z][a-z0-9-]*/\S+$")


class ZenohConfigError(ConfigError, can.CanInitializationError):
    """A Zenoh bus option is invalid (one line: which option, what was expected)."""


def _as_endpoints(value: Any, name: str) -> tuple[str, ...]:
    """Endpoints from a list/tuple, or a comma/space separated string (python-can config files)."""
    if value is None:
        return ()
    if isinstance(value, str):
        items = [part for part in re.split(r"[,\s]+", value.strip()) if part]
    elif isinstance(value, list | tuple):
        items = list(value)
    else:
        raise ZenohConfigError(
            f"zenoh bus option {name}: expected a list of endpoints, got {value!r}"
        )
    for item in items:
        if not isinstance(item, str) or not _ENDPOINT_RE.match(item):
            raise ZenohConfigError(
                f"zenoh bus option {name}: {item!r} is not an endpoint like 'tcp/127.0.0.1:7447'"
            )
    return tuple(items)


def as_bool(value: Any, name: str) -> bool:
    """A boolean option given as bool, 0/1 or a string such as 'true'/'false'."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in ("1", "true", "yes", "on"):
        return True
    if isinstance(value, str) and value.strip().lower() in ("0", "false", "no", "off"):
        return False
    raise ZenohConfigError(f"zenoh bus option {name}: expected true or false, got {value!r}")


def as_number(value: Any, name: str, lo: float, hi: float) -> float:
    """A number option (also from a string) within [lo, hi]."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ZenohConfigError(
            f"zenoh bus option {name}: expected a number, got {value!r}"
        ) from None
    if not lo <= number <= hi:
        raise ZenohConfigError(f"zenoh bus option {name}: {number:g} is outside {lo:g}..{hi:g}")
    return number


@dataclass(frozen=True)
class ZenohOptions:
    """How a bus reaches its peers. ``auto`` is true when no explicit endpoint or file is given."""

    port: int = DEFAULT_PORT
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    mode: str | None = None
    router: str | None = None
    zenoh_config: str | None = None
    open_timeout_s: float = 5.0

    @property
    def auto(self) -> bool:
        """True when the bus uses the loopback auto hub."""
        return not (self.listen or self.connect or self.router or self.zenoh_config)

    @classmethod
    def from_kwargs(cls, **values: Any) -> ZenohOptions:
        """Validate options as they come from python-can (kwargs, config files, CLI strings)."""
        unknown = sorted(set(values) - {f.name for f in fields(cls)})
        if unknown:
            raise ZenohConfigError(f"zenoh bus: unknown session option(s) {', '.join(unknown)}")
        port = values.get("port", DEFAULT_PORT)
        mode = values.get("mode")
        router = values.get("router")
        zenoh_config = values.get("zenoh_config")
        port_int = int(as_number(port, "port", 1, 65535))
        if port_int != as_number(port, "port", 1, 65535):
            raise ZenohConfigError(f"zenoh bus option port: expected an integer, got {port!r}")
        if mode is not None and mode not in MODES:
            raise ZenohConfigError(f"zenoh bus option mode: expected one of {MODES}, got {mode!r}")
        if router is not None and (not isinstance(router, str) or not _ENDPOINT_RE.match(router)):
            raise ZenohConfigError(
                f"zenoh bus option router: {router!r} is not an endpoint like 'tcp/192.0.2.10:7447'"
            )
        if zenoh_config is not None and not Path(str(zenoh_config)).is_file():
            raise ZenohConfigError(f"zenoh bus option zenoh_config: no such file {zenoh_config!s}")
        open_timeout_s = as_number(values.get("open_timeout_s", 5.0), "open_timeout_s", 0.0, 600.0)
        options = cls(
            port=port_int,
            listen=_as_endpoints(values.get("listen"), "listen"),
            connect=_as_endpoints(values.get("connect"), "connect"),
            mode=mode,
            router=router,
            zenoh_config=None if zenoh_config is None else str(zenoh_config),
            open_timeout_s=open_timeout_s,
        )
        if options.auto and mode is not None:
            raise ZenohConfigError(
                "zenoh bus option mode: needs listen, connect, router or zenoh_config "
                "(the default loopback hub chooses modes itself)"
            )
        if router is not None and mode not in (None, "client"):
            raise ZenohConfigError(f"zenoh bus option router: implies mode 'client', not {mode!r}")
        return options


def _insert(cfg: zenoh.Config, key: str, value: object) -> None:
    cfg.insert_json5(key, json.dumps(value))


def config_value(cfg: zenoh.Config, key: str) -> Any:
    """A config value as Python data (``None`` when unset)."""
    return json.loads(cfg.get_json(key))


def _quiet_scouting(cfg: zenoh.Config, only_if_unset: bool) -> None:
    """Multicast and gossip scouting off (kept if a config file already set them)."""
    for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        if not only_if_unset or config_value(cfg, key) is None:
            _insert(cfg, key, False)
    if config_value(cfg, "scouting/delay") is None:
        _insert(cfg, "scouting/delay", 0)


def hub_config(port: int) -> zenoh.Config:
    """A router listening on tcp/127.0.0.1:<port> only, failing at once if the port is taken."""
    cfg = zenoh.Config()
    _insert(cfg, "mode", "router")
    _insert(cfg, "listen/endpoints", [f"tcp/{LOOPBACK_HOST}:{port}{_HUB_LINK_TUNING}"])
    _insert(cfg, "listen/exit_on_failure", True)
    _insert(cfg, "listen/timeout_ms", 0)
    _insert(cfg, "connect/endpoints", [])
    _insert(cfg, "timestamping/enabled", False)
    _quiet_scouting(cfg, only_if_unset=False)
    return cfg


def client_config(port: int, handshake_timeout_s: float = 5.0) -> zenoh.Config:
    """A client of the loopback hub that reconnects quickly when the hub moves."""
    cfg = zenoh.Config()
    _insert(cfg, "transport/unicast/open_timeout", max(500, int(handshake_timeout_s * 1000)))
    _insert(cfg, "mode", "client")
    _insert(cfg, "connect/endpoints", [f"tcp/{LOOPBACK_HOST}:{port}{_HUB_LINK_TUNING}"])
    _insert(cfg, "listen/endpoints", [])
    cfg.insert_json5("connect/retry", _RECONNECT_RETRY)
    _quiet_scouting(cfg, only_if_unset=False)
    return cfg


def explicit_config(options: ZenohOptions) -> zenoh.Config:
    """The one session of an explicitly configured bus (file first, then the given options)."""
    if options.zenoh_config is not None:
        try:
            cfg = zenoh.Config.from_file(options.zenoh_config)
        except zenoh.ZError as exc:
            raise ZenohConfigError(f"zenoh_config {options.zenoh_config}: {exc}") from None
    else:
        cfg = zenoh.Config()
    default_listen = config_value(zenoh.Config(), "listen/endpoints")
    mode = options.mode or ("client" if options.router else None)
    if mode is not None:
        _insert(cfg, "mode", mode)
    elif config_value(cfg, "mode") is None:
        _insert(cfg, "mode", "peer")
    mode = str(config_value(cfg, "mode"))
    connect = list(options.connect) + ([options.router] if options.router else [])
    if connect:
        _insert(cfg, "connect/endpoints", connect)
    if options.listen:
        _insert(cfg, "listen/endpoints", list(options.listen))
    elif config_value(cfg, "listen/endpoints") == default_listen:
        # Zenoh's built-in default binds every interface ([::]); ours binds loopback only.
        loopback = {
            "peer": [f"tcp/{LOOPBACK_HOST}:0"],
            "router": [f"tcp/{LOOPBACK_HOST}:{options.port}"],
            "client": [],
        }
        _insert(cfg, "listen/endpoints", loopback.get(mode, []))
    _quiet_scouting(cfg, only_if_unset=True)
    return cfg


def _open(cfg: zenoh.Config) -> zenoh.Session:
    return zenoh.open(cfg)


def try_open_hub(port: int) -> zenoh.Session | None:
    """Open the loopback hub on ``port``; ``None`` if another process (or bus) already holds it."""
    try:
        return _open(hub_config(port))
    except zenoh.ZError:
        return None


class ZenohLink:
    """The sessions behind one bus: ``session`` carries its traffic; ``hub`` is set while it hosts
    the loopback hub (auto mode). A supervisor thread takes the hub over when it disappears."""

    def __init__(self, options: ZenohOptions, name: str = "zenoh-can") -> None:
        self.options = options
        self.hub: zenoh.Session | None = None
        self._stop = threading.Event()
        self._supervisor: threading.Thread | None = None
        self.takeovers = 0
        if options.auto:
            self.session = self._open_auto()
            self._supervisor = threading.Thread(
                target=self._supervise, name=f"{name}-supervisor", daemon=True
            )
            self._supervisor.start()
        else:
            try:
                self.session = _open(explicit_config(options))
            except zenoh.ZError as exc:
                raise can.CanInitializationError(f"zenoh session failed to open: {exc}") from None

    @property
    def is_hub(self) -> bool:
        """True while this link hosts the loopback hub."""
        return self.hub is not None

    def describe(self) -> str:
        """One line: how this link is connected."""
        opts = self.options
        if opts.auto:
            role = "hub" if self.is_hub else "client"
            return f"auto tcp/{LOOPBACK_HOST}:{opts.port} ({role})"
        parts = [f"mode {opts.mode or ('client' if opts.router else 'peer/from file')}"]
        if opts.router:
            parts.append(f"router {opts.router}")
        if opts.connect:
            parts.append("connect " + ",".join(opts.connect))
        if opts.listen:
            parts.append("listen " + ",".join(opts.listen))
        if opts.zenoh_config:
            parts.append(f"config {opts.zenoh_config}")
        return "explicit " + " ".join(parts)

    def _open_auto(self) -> zenoh.Session:
        """The hub's router session when this link wins the port (one hop to every client, no
        client session of its own), else a client session of the hub."""
        port = self.options.port
        deadline = time.monotonic() + self.options.open_timeout_s
        last_error = "no attempt"
        while True:
            self.hub = try_open_hub(port)
            if self.hub is not None:
                return self.hub
            try:
                remaining_s = deadline - time.monotonic()
                return _open(client_config(port, handshake_timeout_s=remaining_s))
            except zenoh.ZError as exc:
                last_error = str(exc)
            if time.monotonic() >= deadline:
                raise can.CanInitializationError(
                    f"zenoh bus: could neither listen on nor connect to tcp/{LOOPBACK_HOST}:{port} "
                    f"within {self.options.open_timeout_s:g} s ({last_error})"
                )
            time.sleep(_RETRY_PAUSE_S)

    def _supervise(self) -> None:
        """Take the hub over when the client has had no router for a short grace period."""
        down_since: float | None = None
        grace_s = _TAKEOVER_GRACE_S + random.uniform(0.0, _TAKEOVER_JITTER_S)
        while not self._stop.wait(_SUPERVISE_PERIOD_S):
            if self.hub is not None:
                continue
            try:
                connected = bool(self.session.info.routers_zid())
            except zenoh.ZError:
                return
            now = time.monotonic()
            if connected:
                down_since = None
                continue
            if down_since is None:
                down_since = now
                continue
            if now - down_since < grace_s:
                continue
            hub = try_open_hub(self.options.port)
            if self._stop.is_set():
                if hub is not None:
                    hub.close()
                return
            if hub is not None:
                self.hub = hub
                self.takeovers += 1
                log.info("zenoh bus took over the hub on port %d", self.options.port)
            down_since = now

    def _close_hub(self) -> None:
        hub, self.hub = self.hub, None
        if hub is not None:
            hub.close()

    def close(self) -> None:
        """Stop the supervisor, close the session, then release the hub port (idempotent)."""
        self._stop.set()
        if self._supervisor is not None and self._supervisor is not threading.current_thread():
            self._supervisor.join(timeout=2.0)
        if self.session is self.hub:
            self.hub = None
        if not self.session.is_closed():
            self.session.close()
        self._close_hub()


def detect_channels(key_prefix: str, port: int = DEFAULT_PORT, timeout_s: float = 0.5) -> list[str]:
    """Channels with a bus open on the loopback hub at ``port`` (none if no hub answers)."""
    cfg = client_config(port, handshake_timeout_s=timeout_s)
    _insert(cfg, "connect/timeout_ms", int(timeout_s * 1000))
    _insert(cfg, "connect/exit_on_failure", True)
    try:
        session = _open(cfg)
    except zenoh.ZError:
        return []
    prefix = key_prefix.strip("/") + "/"
    names: list[str] = []
    try:
        for reply in session.liveliness().get(f"{prefix}**/bus/*", timeout=timeout_s):
            if reply.ok is None:
                continue
            key = str(reply.ok.key_expr)
            name = key[len(prefix):].rsplit("/bus/", 1)[0]
            if key.startswith(prefix) and name not in names:
                names.append(name)
    except zenoh.ZError:
        pass
    finally:
        session.close()
    return names
