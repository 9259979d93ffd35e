"""A rosbridge v2 server: the JSON protocol of RobotWebTools' rosbridge_suite over WebSocket.

Unmodified rosbridge clients (roslibpy, roslibjs) connect to it. Supported operations:

- ``advertise`` / ``unadvertise`` ``{topic, type}``: a client announces what it will publish;
- ``publish`` ``{topic, msg}``: both ways. The server publishes its topics to subscribers; a client's
  publication goes to the server's handler for that topic, if any, and to the other subscribers;
- ``subscribe`` ``{topic, id, throttle_rate, queue_length}`` with rosbridge's semantics:
  ``throttle_rate`` (ms) is the least time between two messages, ``queue_length`` the number of
  messages kept while throttled (0: drop them). Several subscriptions of one client to one topic are
  merged (least throttle, longest queue), as rosbridge does;
- ``unsubscribe`` ``{topic, id}`` (without ``id``: every subscription of the client to the topic);
- ``call_service`` ``{service, args, id}`` -> ``service_response {id, service, values, result}``;
  a failure is ``result: false`` with the reason as ``values``;
- ``auth`` ``{mac}``: presents the access token (rosauth's operation; the token goes in ``mac``).
  The token may also be given in the URL: ``ws://host:port/?token=...``;
- ``set_level`` ``{level}``: ``status`` messages (``error``, ``warning``, ``info``) are sent only to
  a client that asked for them, because roslibpy raises on any ``status`` message.

Browsers: the WebSocket handshake's ``Origin`` must be the page's own (same host as the request,
the page's port) or one of ``config.allowed_origins``; any other is refused with HTTP 403, so a page
served from another local port cannot read the telemetry or take the slots. An ``id`` that is not a
string or a finite number (NaN, objects) is not echoed.

Everything a client sends is untrusted: bad JSON, unknown operations, binary frames, frames over
``max_frame_bytes``, floods (token bucket per client) and too many clients are refused or dropped,
and never stop the server. All frames sent are text.

The server runs its own asyncio loop in a daemon thread. :meth:`RosbridgeServer.publish` is the
only entry point of the control loop: it puts the message in a bounded inbox and returns; when the
inbox is full the message is dropped and counted. Each client has its own bounded outgoing queue: a
slow or dead client loses its oldest messages and slows nobody else.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from .config import GroundStationConfig, GroundStationError

LOG = logging.getLogger(__name__)

TopicHandler = Callable[[dict[str, Any], "ClientInfo"], None]
ServiceHandler = Callable[[dict[str, Any], "ClientInfo"], dict[str, Any]]

_LEVELS = {"none": 0, "error": 1, "warning": 2, "info": 3}


@dataclass
class ClientInfo:
    """What a handler knows of the client that sent a message."""

    id: int
    address: str
    authorized: bool


@dataclass
class _Topic:
    name: str
    type: str
    server_owned: bool = False  # only the server publishes it
    latched: bool = False  # the last message is sent to each new subscriber
    last: str | None = None  # last frame, for latched topics
    handler: TopicHandler | None = None  # receives client publications
    protected: bool = True  # a client publication needs the token


@dataclass
class _Service:
    name: str
    type: str
    handler: ServiceHandler
    protected: bool


class _Subscription:
    """One client's subscription to one topic (its subscribe ids merged)."""

    def __init__(self, client: _Client, topic: str) -> None:
        self.client = client
        self.topic = topic
        self.ids: dict[str | None, tuple[float, int]] = {}
        self.throttle = 0.0  # s
        self.queue_length = 0
        self.last_sent = -math.inf
        self.pending: deque[str] = deque(maxlen=1)
        self.timer: asyncio.TimerHandle | None = None

    def update(self) -> None:
        self.throttle = min(v[0] for v in self.ids.values()) / 1000.0
        self.queue_length = max(v[1] for v in self.ids.values())
        self.pending = deque(self.pending, maxlen=max(self.queue_length, 1))

    def offer(self, frame: str, now: float, loop: asyncio.AbstractEventLoop) -> None:
        if self.throttle <= 0.0 or now - self.last_sent >= self.throttle:
            if not self.pending:
                self.last_sent = now
                self.client.send(frame)
                return
        if self.queue_length == 0:
            self.client.dropped += 1  # throttled without a queue: rosbridge drops it too
            return
        if len(self.pending) == self.pending.maxlen:
            self.client.dropped += 1
        self.pending.append(frame)
        if self.timer is None:
            delay = max(self.last_sent + self.throttle - now, 0.0)
            self.timer = loop.call_later(delay, self._flush, loop)

    def _flush(self, loop: asyncio.AbstractEventLoop) -> None:
        self.timer = None
        if not self.pending:
            return
        now = time.monotonic()
        self.last_sent = now
        self.client.send(self.pending.popleft())
        if self.pending:
            self.timer = loop.call_later(self.throttle, self._flush, loop)

    def cancel(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None


class _Client:
    def __init__(self, cid: int, ws: ServerConnection, config: GroundStationConfig, authorized: bool) -> None:
        self.id = cid
        self.ws = ws
        self.address = str(ws.remote_address[0]) if ws.remote_address else "?"
        self.authorized = authorized
        self.level = 0
        self.out: deque[str] = deque(maxlen=config.client_queue)
        self.wake = asyncio.Event()
        self.subs: dict[str, _Subscription] = {}
        self.advertised: dict[str, str] = {}
        self.dropped = 0  # outgoing messages lost (slow client, throttling)
        self.refused = 0  # incoming messages refused (flood, token, malformed)
        self.tokens = float(config.burst_messages)
        self.rate = config.max_messages_per_s
        self.burst = float(config.burst_messages)
        self.stamp = time.monotonic()

    def info(self) -> ClientInfo:
        return ClientInfo(self.id, self.address, self.authorized)

    def send(self, frame: str) -> None:
        if len(self.out) == self.out.maxlen:
            self.dropped += 1
        self.out.append(frame)
        self.wake.set()

    def status(self, level: str, text: str, msg_id: Any = None) -> None:
        if _LEVELS[level] <= self.level:
            frame: dict[str, Any] = {"op": "status", "level": level, "msg": text}
            if msg_id is not None:
                frame["id"] = msg_id
            self.send(encode(frame))

    def take_token(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True

    async def writer(self) -> None:
        try:
            while True:
                await self.wake.wait()
                self.wake.clear()
                while self.out:
                    await self.ws.send(self.out.popleft())
        except ConnectionClosed:
            pass


@dataclass
class ServerStats:
    """Counters of the server's life (read from any thread)."""

    published: int = 0  # messages handed in by publish()
    inbox_dropped: int = 0  # publish() found the inbox full
    clients: int = 0  # connected now
    connections: int = 0  # accepted since start
    refused_connections: int = 0  # over max_clients
    refused_messages: int = 0  # malformed, flood, unauthorised
    client_dropped: int = 0  # lost in slow clients' queues (closed clients included)
    errors: list[str] = field(default_factory=list)  # last handler errors (at most 20)


def _finite(x: Any) -> Any:
    """JSON has no inf or NaN: they become null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def message_id(msg: dict[str, Any]) -> str | int | float | None:
    """A message's ``id`` as it may be echoed: a string or a finite number, else None (NaN and
    Infinity, which Python's JSON reader accepts, would make the reply invalid JSON)."""
    v = msg.get("id")
    if isinstance(v, str):
        return v[:256]
    if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
        return v
    return None


def origin_allowed(origin: str | None, host: str | None, page_port: int, allowed: tuple[str, ...]) -> bool:
    """Whether a WebSocket handshake's ``Origin`` may connect: none (not a browser), ``*`` or a listed
    origin, or the page's own (the host the request was sent to, the page's port)."""
    if origin is None:
        return True
    origin = origin.rstrip("/")
    if "*" in allowed or origin in {o.rstrip("/") for o in allowed}:
        return True
    try:
        o = urlsplit(origin)
        h = urlsplit("//" + (host or ""))
        o_port = o.port or (443 if o.scheme == "https" else 80)
    except ValueError:
        return False
    return (
        o.scheme in ("http", "https")
        and bool(o.hostname)
        and o.hostname == h.hostname
        and o_port == page_port
    )


def encode(obj: dict[str, Any]) -> str:
    """A JSON text frame; non-finite floats become null."""
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":"))
    except ValueError:
        return json.dumps(_finite(obj), allow_nan=False, separators=(",", ":"))


class RosbridgeServer:
    """The rosbridge v2 WebSocket server (see the module docstring).

    Args:
        config: where to listen and the limits; ``config.token`` must be set.
        name: a label for logs.
    """

    def __init__(self, config: GroundStationConfig, name: str = "mpc-teleop") -> None:
        if not config.token:
            raise GroundStationError("the rosbridge server needs an access token (config.with_token())")
        self.config = config
        self.name = name
        self.stats = ServerStats()
        self._topics: dict[str, _Topic] = {}
        self._services: dict[str, _Service] = {}
        self._inbox: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=config.inbox_size)
        self._wake_pending = False
        self._clients: dict[int, _Client] = {}
        self._next_id = 1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Future[None] | None = None
        self._start_error: BaseException | None = None
        self.port = 0
        self.page_port = config.http_port  # the page's port (set by the station once it listens)
        self._on_disconnect: list[Callable[[ClientInfo], None]] = []
        self.add_service("/rosapi/topics", "rosapi/Topics", self._rosapi_topics, protected=False)
        self.add_service("/rosapi/topic_type", "rosapi/TopicType", self._rosapi_topic_type, protected=False)
        self.add_service("/rosapi/services", "rosapi/Services", self._rosapi_services, protected=False)

    # --- registration (before or after start; from any thread) ---------------------------------
    def advertise(self, topic: str, type_: str, *, latched: bool = False) -> None:
        """Declare a topic the server publishes."""
        self._topics[topic] = _Topic(topic, type_, server_owned=True, latched=latched)

    def on_publish(self, topic: str, type_: str, handler: TopicHandler, *, protected: bool = True) -> None:
        """Receive client publications on ``topic`` (in the server thread; keep ``handler`` short).
        With ``protected``, a client without the token is refused."""
        self._topics[topic] = _Topic(topic, type_, handler=handler, protected=protected)

    def add_service(self, name: str, type_: str, handler: ServiceHandler, *, protected: bool = True) -> None:
        """Serve ``call_service`` on ``name``; ``handler(args, client) -> values`` runs in the server
        thread; an exception becomes ``result: false``."""
        self._services[name] = _Service(name, type_, handler, protected)

    def on_disconnect(self, callback: Callable[[ClientInfo], None]) -> None:
        """Call ``callback(client)`` (server thread) when a client's connection ends."""
        self._on_disconnect.append(callback)

    # --- the control loop's side -----------------------------------------------------------------
    def publish(self, topic: str, msg: dict[str, Any]) -> bool:
        """Hand a message to the server thread; never blocks. False when it was dropped (inbox full
        or server not running)."""
        loop = self._loop
        if loop is None:
            return False
        try:
            self._inbox.put_nowait((topic, msg))
        except queue.Full:
            self.stats.inbox_dropped += 1
            return False
        self.stats.published += 1
        if not self._wake_pending:
            self._wake_pending = True
            try:
                loop.call_soon_threadsafe(self._drain)
            except RuntimeError:  # the loop closed under us
                return False
        return True

    # --- life ------------------------------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> int:
        """Start the server thread; returns the bound port."""
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-rosbridge", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise GroundStationError("the rosbridge server did not start in time")
        if self._start_error is not None:
            raise GroundStationError(
                f"cannot serve rosbridge on {self.config.host}:{self.config.ws_port}: {self._start_error}"
            )
        return self.port

    def stop(self, timeout: float = 5.0) -> None:
        """Close every connection and end the thread."""
        loop, fut = self._loop, self._stop
        if loop is not None and fut is not None and not loop.is_closed():

            def finish() -> None:
                if not fut.done():
                    fut.set_result(None)

            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(finish)
        if self._thread is not None:
            self._thread.join(timeout)
        self._loop = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and self._loop is not None

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported to start()
            self._start_error = exc
            self._ready.set()

    async def _main(self) -> None:
        loop = asyncio.get_running_loop()
        self._stop = loop.create_future()
        cfg = self.config
        async with serve(
            self._handle,
            cfg.host,
            cfg.ws_port,
            process_request=self._admit,
            max_size=cfg.max_frame_bytes,
            max_queue=16,
            compression=None,  # compressing each frame per client costs the loop's CPU
            ping_interval=5.0,
            ping_timeout=10.0,
            close_timeout=2.0,
        ) as server:
            self.port = int(next(iter(server.sockets)).getsockname()[1])
            self._loop = loop
            self._ready.set()
            await self._stop
            self._loop = None
            # a graceful close for every client, briefly; then cut whoever did not answer
            clients = list(self._clients.values())
            closing = [asyncio.ensure_future(c.ws.close(1001, "ground station stopping")) for c in clients]
            if closing:
                await asyncio.wait(closing, timeout=0.5)
            for c in clients:
                if c.ws.transport is not None:
                    c.ws.transport.abort()
            server.close(close_connections=False)
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(server.wait_closed(), 1.0)

    # --- connections -----------------------------------------------------------------------------
    def _admit(self, connection: ServerConnection, request: Any) -> Any:
        headers = getattr(request, "headers", {})
        if not origin_allowed(
            headers.get("Origin"), headers.get("Host"), self.page_port, self.config.allowed_origins
        ):
            self.stats.refused_connections += 1
            return connection.respond(HTTPStatus.FORBIDDEN, "origin not allowed\n")
        if len(self._clients) >= self.config.max_clients:
            self.stats.refused_connections += 1
            return connection.respond(HTTPStatus.SERVICE_UNAVAILABLE, "too many ground-station clients\n")
        return None

    def _token_ok(self, token: Any) -> bool:
        return isinstance(token, str) and hmac.compare_digest(token.encode(), self.config.token.encode())

    async def _handle(self, ws: ServerConnection) -> None:
        query = parse_qs(urlsplit(ws.request.path).query) if ws.request is not None else {}
        authorized = self._token_ok((query.get("token") or [""])[0])
        client = _Client(self._next_id, ws, self.config, authorized)
        self._next_id += 1
        self._clients[client.id] = client
        self.stats.clients = len(self._clients)
        self.stats.connections += 1
        writer = asyncio.create_task(client.writer())
        try:
            async for raw in ws:
                self._receive(client, raw)
        except ConnectionClosed:
            pass
        finally:
            writer.cancel()
            for sub in client.subs.values():
                sub.cancel()
            self.stats.client_dropped += client.dropped
            self._clients.pop(client.id, None)
            self.stats.clients = len(self._clients)
            for callback in self._on_disconnect:
                try:
                    callback(client.info())
                except Exception as exc:  # a hook must not end the server
                    self._note_error(f"disconnect hook: {exc!r}")

    def _refuse(self, client: _Client, text: str, msg_id: Any = None, level: str = "error") -> None:
        client.refused += 1
        self.stats.refused_messages += 1
        client.status(level, text, msg_id)

    def _receive(self, client: _Client, raw: str | bytes) -> None:
        if not client.take_token():
            client.refused += 1
            self.stats.refused_messages += 1
            return  # flood: drop silently, answering would only feed it
        if isinstance(raw, bytes):
            self._refuse(client, "binary frames are not supported; send JSON text")
            return
        try:
            msg = json.loads(raw)
        except (ValueError, RecursionError):
            self._refuse(client, "frame is not JSON")
            return
        if not isinstance(msg, dict) or not isinstance(msg.get("op"), str):
            self._refuse(client, "a rosbridge message is a JSON object with an 'op'")
            return
        op = msg["op"]
        handler = self._ops.get(op)
        if handler is None:
            self._refuse(client, f"unsupported operation '{op[:40]}'", message_id(msg), "warning")
            return
        try:
            handler(self, client, msg)
        except Exception as exc:  # a bad message must never end the connection or the server
            self._note_error(f"{op}: {exc!r}")
            self._refuse(client, f"{op} failed: {exc}", message_id(msg))

    def _note_error(self, text: str) -> None:
        self.stats.errors.append(text[:200])
        del self.stats.errors[:-20]
        LOG.debug("rosbridge: %s", text)

    def _readable(self, client: _Client) -> bool:
        return client.authorized or not self.config.read_needs_token

    # --- operations ------------------------------------------------------------------------------
    def _op_auth(self, client: _Client, msg: dict[str, Any]) -> None:
        if self._token_ok(msg.get("mac", msg.get("token"))):
            client.authorized = True
            client.status("info", "authorized", message_id(msg))
        else:
            client.authorized = False
            self._refuse(client, "wrong access token", message_id(msg))

    def _op_set_level(self, client: _Client, msg: dict[str, Any]) -> None:
        level = msg.get("level")
        if level not in _LEVELS:
            self._refuse(client, f"level must be one of {', '.join(_LEVELS)}", message_id(msg))
            return
        client.level = _LEVELS[level]

    def _topic_name(self, client: _Client, msg: dict[str, Any]) -> str | None:
        topic = msg.get("topic")
        if not isinstance(topic, str) or not topic or len(topic) > 256:
            self._refuse(client, "'topic' must be a non-empty string", message_id(msg))
            return None
        return topic

    def _client_topic(self, client: _Client, msg: dict[str, Any]) -> tuple[str, _Topic | None] | None:
        """The topic a client wants to write and what is known of it; None (refused) for a bad
        name or one of the ground station's own topics."""
        topic = self._topic_name(client, msg)
        if topic is None:
            return None
        known = self._topics.get(topic)
        if known is not None and known.server_owned:
            self._refuse(client, f"{topic} is published by the ground station", message_id(msg))
            return None
        return topic, known

    def _op_advertise(self, client: _Client, msg: dict[str, Any]) -> None:
        named = self._client_topic(client, msg)
        if named is None:
            return
        topic, known = named
        if not client.authorized:
            self._refuse(client, f"advertise {topic}: access token required", message_id(msg))
            return
        if len(client.advertised) >= self.config.max_subscriptions:
            self._refuse(client, "too many advertised topics", message_id(msg))
            return
        given = msg.get("type")
        type_ = given if isinstance(given, str) else ""
        client.advertised[topic] = type_
        if known is None:
            self._topics[topic] = _Topic(topic, type_)

    def _op_unadvertise(self, client: _Client, msg: dict[str, Any]) -> None:
        topic = self._topic_name(client, msg)
        if topic is not None:
            client.advertised.pop(topic, None)

    def _op_publish(self, client: _Client, msg: dict[str, Any]) -> None:
        named = self._client_topic(client, msg)
        if named is None:
            return
        topic, known = named
        body = msg.get("msg")
        if not isinstance(body, dict):
            self._refuse(client, f"publish {topic}: 'msg' must be an object", message_id(msg))
            return
        if not client.authorized and (known is None or known.protected):
            self._refuse(client, f"publish {topic}: access token required", message_id(msg))
            return
        if known is None:
            known = self._topics[topic] = _Topic(topic, client.advertised.get(topic, ""))
        if known.handler is not None:
            try:
                known.handler(body, client.info())
            except Exception as exc:
                self._note_error(f"handler of {topic}: {exc!r}")
                self._refuse(client, f"publish {topic}: {exc}", message_id(msg))
                return
        self._deliver(topic, encode({"op": "publish", "topic": topic, "msg": body}), exclude=client.id)

    def _op_subscribe(self, client: _Client, msg: dict[str, Any]) -> None:
        topic = self._topic_name(client, msg)
        if topic is None:
            return
        if not self._readable(client):
            self._refuse(client, f"subscribe {topic}: access token required", message_id(msg))
            return
        throttle = msg.get("throttle_rate", 0) or 0
        length = msg.get("queue_length", 0) or 0
        if not isinstance(throttle, int | float) or not math.isfinite(throttle) or throttle < 0:
            self._refuse(client, "throttle_rate must be a non-negative number of ms", message_id(msg))
            return
        if not isinstance(length, int | float) or not math.isfinite(length) or length < 0:
            self._refuse(client, "queue_length must be a non-negative integer", message_id(msg))
            return
        sub = client.subs.get(topic)
        if sub is None:
            if len(client.subs) >= self.config.max_subscriptions:
                self._refuse(client, "too many subscriptions", message_id(msg))
                return
            sub = client.subs[topic] = _Subscription(client, topic)
        raw_id = message_id(msg)
        sub_id = raw_id if isinstance(raw_id, str) or raw_id is None else str(raw_id)
        if sub_id not in sub.ids and len(sub.ids) >= self.config.max_subscriptions:
            self._refuse(client, "too many subscriptions", message_id(msg))
            return
        sub.ids[sub_id] = (min(float(throttle), 3.6e6), min(int(length), 1000))
        sub.update()
        known = self._topics.get(topic)
        if known is not None and known.latched and known.last is not None:
            client.send(known.last)

    def _op_unsubscribe(self, client: _Client, msg: dict[str, Any]) -> None:
        topic = self._topic_name(client, msg)
        if topic is None:
            return
        sub = client.subs.get(topic)
        if sub is None:
            return
        raw_id = message_id(msg)
        sub_id = raw_id if isinstance(raw_id, str) or raw_id is None else str(raw_id)
        if sub_id is not None and sub_id in sub.ids:
            del sub.ids[sub_id]
        else:
            sub.ids.clear()
        if sub.ids:
            sub.update()
        else:
            sub.cancel()
            del client.subs[topic]

    def _op_call_service(self, client: _Client, msg: dict[str, Any]) -> None:
        name = msg.get("service")
        msg_id = message_id(msg)

        def reply(values: Any, result: bool) -> None:
            frame: dict[str, Any] = {
                "op": "service_response",
                "service": name,
                "values": values,
                "result": result,
            }
            if msg_id is not None:
                frame["id"] = msg_id
            client.send(encode(frame))

        service = self._services.get(name) if isinstance(name, str) else None
        if service is None:
            self._refuse(client, f"unknown service {str(name)[:80]}", msg_id)
            reply(f"unknown service {str(name)[:80]}", False)
            return
        if (service.protected and not client.authorized) or not self._readable(client):
            self._refuse(client, f"{name}: access token required", msg_id)
            reply("access token required", False)
            return
        args = msg.get("args") or {}
        if not isinstance(args, dict):
            reply("'args' must be an object", False)
            return
        try:
            values = service.handler(args, client.info())
        except Exception as exc:
            self._note_error(f"service {name}: {exc!r}")
            reply(str(exc) or type(exc).__name__, False)
            return
        reply(values, True)

    _ops: dict[str, Callable[[RosbridgeServer, _Client, dict[str, Any]], None]] = {
        "auth": _op_auth,
        "set_level": _op_set_level,
        "advertise": _op_advertise,
        "unadvertise": _op_unadvertise,
        "publish": _op_publish,
        "subscribe": _op_subscribe,
        "unsubscribe": _op_unsubscribe,
        "call_service": _op_call_service,
    }

    # --- built-in services -----------------------------------------------------------------------
    def _rosapi_topics(self, args: dict[str, Any], client: ClientInfo) -> dict[str, Any]:
        topics = sorted(self._topics.values(), key=lambda t: t.name)
        return {"topics": [t.name for t in topics], "types": [t.type for t in topics]}

    def _rosapi_topic_type(self, args: dict[str, Any], client: ClientInfo) -> dict[str, Any]:
        topic = args.get("topic")
        known = self._topics.get(topic) if isinstance(topic, str) else None
        return {"type": known.type if known is not None else ""}  # rosapi answers "" for unknown

    def _rosapi_services(self, args: dict[str, Any], client: ClientInfo) -> dict[str, Any]:
        return {"services": sorted(self._services)}

    # --- fan-out (server thread) -----------------------------------------------------------------
    def _drain(self) -> None:
        self._wake_pending = False
        while True:
            try:
                topic, msg = self._inbox.get_nowait()
            except queue.Empty:
                return
            try:
                frame = encode({"op": "publish", "topic": topic, "msg": msg})
            except (TypeError, ValueError) as exc:
                self._note_error(f"cannot encode {topic}: {exc!r}")
                continue
            known = self._topics.get(topic)
            if known is not None and known.latched:
                known.last = frame
            self._deliver(topic, frame)

    def _deliver(self, topic: str, frame: str, exclude: int | None = None) -> None:
        loop = asyncio.get_running_loop()
        now = time.monotonic()
        for client in list(self._clients.values()):
            if client.id == exclude:
                continue
            sub = client.subs.get(topic)
            if sub is not None:
                sub.offer(frame, now, loop)

    def client_counters(self) -> list[dict[str, Any]]:
        """Per-client counters (for tests and the status service)."""
        return [
            {
                "id": c.id,
                "address": c.address,
                "authorized": c.authorized,
                "dropped": c.dropped,
                "refused": c.refused,
            }
            for c in list(self._clients.values())
        ]
