"""
The web server of ``HumanFeedbackCallback``: it serves the teaching page and talks to it over a websocket, in a
background thread. It never touches the model: it checks what the page sends and queues the label and control
events, which the callback drains on the training thread.
"""

import asyncio
import collections
import contextlib
import dataclasses
import hmac
import http
import itertools
import json
import logging
import math
import pathlib
import queue
import secrets
import threading
import time
import urllib.parse
from collections.abc import Sequence
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from sb3_policy_shaping.checks import check_positive
from sb3_policy_shaping.token_bucket import TokenBucket

STATIC_DIR = pathlib.Path(__file__).parent / "static"

#: The files the server serves (path -> file name in ``static/``, content type)
STATIC_FILES = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/style.css": ("style.css", "text/css; charset=utf-8"),
}

#: The message types the page may send
LABEL_TYPES = ("label", "advice")
CONTROL_TYPES = ("pause", "resume", "faster", "slower")

#: The largest message from the page that is read (bytes; a longer one is refused, a much longer one closes the socket)
MAX_MESSAGE_BYTES = 8192
#: The most frames a key press may name (the frames shown in the window before it, newest first)
MAX_PRESS_FRAMES = 160

#: Wildcard addresses: a page may reach the server under any name of the machine
WILDCARD_HOSTS = ("0.0.0.0", "::", "")

#: Control messages (pause, resume, faster, slower) a connection may send a second (twice as many at once)
MAX_CONTROLS_PER_SECOND = 5.0
#: Error answers a connection gets a second (twice as many at once); messages refused beyond it are only counted
MAX_ERRORS_PER_SECOND = 10.0
#: The most messages (not frames or states, which replace their unsent predecessor) waiting to go to one page
MAX_OUTGOING = 256
#: The most pages connected at once (another one gets HTTP 503)
MAX_CONNECTIONS = 16
#: The most labels and controls waiting for the training thread, whatever the number of pages (more are refused:
#: the thread handles at most 64 a step, so a label is acknowledged within a few steps)
MAX_QUEUED_EVENTS = 256
#: Seconds a page has for its opening handshake, and for the closing one
OPEN_TIMEOUT = 3.0
CLOSE_TIMEOUT = 1.0
#: Seconds the messages not yet sent (the end of training) have to go out when the server stops
FLUSH_TIMEOUT = 0.5

LOGGER = logging.getLogger(__name__)


class MessageError(ValueError):
    """A message from the page that is refused (the text is sent back to the page)."""


@dataclasses.dataclass(frozen=True)
class LabelEvent:
    """
    A key press turned into a label, as the server queues it for the training thread.

    :param connection: the id of the page's connection
    :param trainer: who gave it (the page's ``trainer`` parameter, else the callback's)
    :param timestep: the time step it is about
    :param action: the action it is about (critique: the action taken; advice: the advised action)
    :param label: 1 or 0 (critique), 1 (advice)
    :param kind: "critique" or "advice"
    :param shown_at: wall-clock time the step's frame was shown (seconds since the epoch), if the page said
    :param pressed_at: wall-clock time of the key press
    :param frames: the frames shown in a window before the press, by the page's clock (credit over time): for each,
        ``(step, appeared, replaced)``, how many seconds before the press it appeared and was replaced (0 for the
        frame on screen), and the action taken at that step; empty: the label is about ``timestep`` only
    """

    connection: int
    trainer: str
    timestep: int
    action: int
    label: int
    kind: str
    shown_at: float | None
    pressed_at: float | None
    frames: tuple[tuple[int, float, float, int], ...] = ()


@dataclasses.dataclass(frozen=True)
class ControlEvent:
    """A pause, resume, faster or slower from a page."""

    connection: int
    command: str


def _optional_time(message: dict[str, Any], key: str) -> float | None:
    value = message.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MessageError(f"{key} must be a finite number (seconds since the epoch) or null")
    return float(value)


def _integer(message: dict[str, Any], key: str) -> int:
    value = message.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError(f"{key} must be an integer, got {json.dumps(value)[:40]}")
    return value


def parse_message(raw: str | bytes, n_actions: int) -> dict[str, Any]:
    """
    Check one message from the page.

    :param raw: the message as received
    :param n_actions: the number of actions of the environment
    :return: the message: ``{"type": "label", "step", "label", "action", "shown_at", "pressed_at"}``,
        ``{"type": "advice", "step", "action", "shown_at", "pressed_at"}`` or ``{"type": <control>}``
    :raises MessageError: on anything else (too long, not JSON, an unknown type, a bad field)
    """
    if isinstance(raw, bytes):
        raise MessageError("binary messages are not accepted")
    if len(raw.encode("utf-8", "surrogatepass")) > MAX_MESSAGE_BYTES:
        raise MessageError(f"message longer than {MAX_MESSAGE_BYTES} bytes")
    try:
        message = json.loads(raw)
    except (ValueError, RecursionError) as error:
        raise MessageError(f"not JSON ({error})") from None
    if not isinstance(message, dict):
        raise MessageError("a message must be a JSON object")
    kind = message.get("type")
    if kind in CONTROL_TYPES:
        return {"type": kind}
    if kind not in LABEL_TYPES:
        raise MessageError(f"unknown message type {json.dumps(kind)[:40]}")
    step = _integer(message, "step")
    if step < 0:
        raise MessageError(f"step must be >= 0, got {step}")
    action = _integer(message, "action")
    if not 0 <= action < n_actions:
        raise MessageError(f"action must be in [0, {n_actions - 1}], got {action}")
    parsed: dict[str, Any] = {"type": kind, "step": step, "action": action}
    if kind == "label":
        label = _integer(message, "label")
        if label not in (0, 1):
            raise MessageError(f"label must be 0 or 1, got {label}")
        parsed["label"] = label
    parsed["shown_at"] = _optional_time(message, "shown_at")
    parsed["pressed_at"] = _optional_time(message, "pressed_at")
    parsed["frames"] = _frames(message)
    return parsed


def _frames(message: dict[str, Any]) -> list[tuple[int, float, float]]:
    """A press's ``frames``: ``[[step, appeared, replaced], ...]`` (seconds before the press), or none."""
    frames = message.get("frames")
    if frames is None:
        return []
    if not isinstance(frames, list) or len(frames) > MAX_PRESS_FRAMES:
        raise MessageError(f"frames must be a list of at most {MAX_PRESS_FRAMES} [step, appeared, replaced]")
    parsed = []
    for frame in frames:
        if not isinstance(frame, list) or len(frame) != 3:
            raise MessageError("frames: each frame must be [step, appeared, replaced]")
        step, appeared, replaced = frame
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise MessageError(f"frames: a step must be an integer >= 0, got {json.dumps(step)[:40]}")
        times = (appeared, replaced)
        if any(isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) for t in times):
            raise MessageError("frames: appeared and replaced must be finite numbers of seconds")
        if not 0 <= replaced <= appeared:
            raise MessageError(f"frames: need 0 <= replaced <= appeared, got {replaced}, {appeared}")
        parsed.append((step, float(appeared), float(replaced)))
    return parsed


#: What a trainer name may hold (besides letters and digits)
TRAINER_CHARACTERS = " -_.@"


def check_trainer_name(name: str) -> str:
    """A trainer name from a page's address: 1 to 64 letters, digits, spaces or ``-_.@``."""
    name = name.strip()
    if not 1 <= len(name) <= 64 or not all(char.isalnum() or char in TRAINER_CHARACTERS for char in name):
        raise MessageError(f"trainer must be 1 to 64 letters, digits, spaces or {TRAINER_CHARACTERS.strip()}")
    return name


def check_trainer(name: Any) -> str:
    """
    The default trainer name of a callback or server (the one a page without ``?trainer=`` teaches under).

    :raises ValueError: naming ``trainer`` and the characters it may hold, if the page could not use it
    """
    try:
        return check_trainer_name(str(name))
    except MessageError:
        raise ValueError(
            f"trainer must be 1 to 64 letters, digits, spaces or the characters {TRAINER_CHARACTERS.strip()!r}, got {name!r}"
        ) from None


class RateLimiter:
    """
    A token bucket: ``rate`` events a second on average, ``burst`` at once.

    :param rate: events per second (> 0)
    :param burst: the largest burst (>= 1)
    """

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = check_positive(rate, "rate")
        self.bucket = TokenBucket(burst)
        self._last = time.monotonic()

    def allow(self) -> bool:
        """Whether one more event is allowed now (and count it if so)."""
        now = time.monotonic()
        self.bucket.add((now - self._last) * self.rate)
        self._last = now
        return self.bucket.take()


#: What a connection sends: a frame or a state replaces an unsent one of its kind, other messages are kept in order
FRAME, STATE, MESSAGE = "frame", "state", "message"


class _Connection:
    """
    One page: its outgoing messages (in order; a newer frame or state replaces an unsent one, at most
    ``MAX_OUTGOING`` others wait, the oldest are dropped) and its rate limits.
    """

    def __init__(self, connection_id: int, websocket: ServerConnection, trainer: str, label_rate: float) -> None:
        self.id = connection_id
        self.websocket = websocket
        self.trainer = trainer
        self.limiter = RateLimiter(label_rate, 2 * label_rate)  # labels, advice and malformed messages
        self.control_limiter = RateLimiter(MAX_CONTROLS_PER_SECOND, 2 * MAX_CONTROLS_PER_SECOND)
        self.error_limiter = RateLimiter(MAX_ERRORS_PER_SECOND, 2 * MAX_ERRORS_PER_SECOND)
        #: (kind, JSON text, the (step, action) of a feedback frame, else None)
        self.outgoing: collections.deque[tuple[str, str, tuple[int, int] | None]] = collections.deque()
        self.wake = asyncio.Event()
        #: The feedback frames this page was sent (step -> action taken): it may label those only
        self.sent: collections.OrderedDict[int, int] = collections.OrderedDict()

    def push(self, text: str, kind: str = MESSAGE, sent: tuple[int, int] | None = None) -> None:
        if kind != MESSAGE:
            # A frame (state) not yet sent is stale: the newer one takes its place (the order of the rest is kept)
            self.outgoing = collections.deque(item for item in self.outgoing if item[0] != kind)
        elif sum(item[0] == MESSAGE for item in self.outgoing) >= MAX_OUTGOING:
            oldest = next(index for index, item in enumerate(self.outgoing) if item[0] == MESSAGE)
            del self.outgoing[oldest]
        self.outgoing.append((kind, text, sent))
        self.wake.set()


class FeedbackServer:
    """
    Serves the teaching page (``static/``) and its websocket (``/ws``) on ``host:port`` in a background thread.

    Every HTTP request and the websocket need ``?token=<token>`` (compared in constant time; otherwise HTTP 403
    and nothing is served); the websocket also needs an ``Origin`` of the server's own address. Messages from the
    page are checked (``parse_message``), rate-limited per connection, and queued in ``events`` as
    ``LabelEvent``/``ControlEvent``; a refused one is answered with ``{"type": "error"}`` and counted in
    ``rejected_messages``. The training thread sends with ``publish_frame``, ``broadcast`` and ``send``.

    :param n_actions: the number of actions (labels outside are refused)
    :param host: the address to bind to
    :param port: the port (0: a free one)
    :param trainer: the trainer name of a page that does not give one (``?trainer=<name>`` in its address)
    :param hello: what each page is told when it connects (action names, reaction time, ...)
    :param max_presses_per_second: the rate of label messages a connection may send (twice as many at once; a
        malformed message counts as one); control messages have their own, smaller limit
        (``MAX_CONTROLS_PER_SECOND``), and a refused message beyond ``MAX_ERRORS_PER_SECOND`` is counted unanswered
    :param sent_history: how many of the most recent frames sent to a page are remembered (its labels for others are
        refused)
    """

    def __init__(
        self,
        n_actions: int,
        host: str = "127.0.0.1",
        port: int = 0,
        trainer: str = "anonymous",
        hello: dict[str, Any] | None = None,
        max_presses_per_second: float = 20.0,
        sent_history: int = 1000,
    ) -> None:
        self.n_actions = int(n_actions)
        self.host = host
        self.requested_port = int(port)
        self.trainer = check_trainer(trainer)
        self.hello = dict(hello or {})
        self.max_presses_per_second = check_positive(max_presses_per_second, "max_presses_per_second")
        self.token = secrets.token_urlsafe(24)
        self.port = self.requested_port
        #: The label and control events from the pages, for the training thread
        self.events: queue.SimpleQueue[LabelEvent | ControlEvent] = queue.SimpleQueue()
        #: Set whenever an event is queued (the training thread waits on it while it paces or pauses)
        self.wake = threading.Event()
        self.rejected_messages = 0
        self._sent_history = int(sent_history)
        self._lock = threading.Lock()
        self._connections: dict[int, _Connection] = {}
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Future | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    # --- the training thread's side -------------------------------------------------------------------------

    @property
    def url(self) -> str:
        """The page's full address, with its token."""
        host = "127.0.0.1" if self.host in WILDCARD_HOSTS else self.host
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/?token={self.token}"

    @property
    def n_viewers(self) -> int:
        """How many pages are connected."""
        return len(self._connections)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, timeout: float = 10.0) -> None:
        """Start serving (returns once the port is bound; raises what stopped it from binding)."""
        if self.running:
            raise RuntimeError("the server is already running")
        self._ready.clear()
        self._error = None
        self._thread = threading.Thread(target=self._run, name="sb3-policy-shaping-feedback-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TimeoutError(f"the feedback server did not start within {timeout} s")
        if self._error is not None:
            self._thread.join()
            self._thread = None
            raise self._error

    def stop(self, timeout: float = 5.0) -> None:
        """
        Close every connection and the listening socket, and end the thread (idempotent). What the pages have not
        received yet gets ``FLUSH_TIMEOUT`` seconds to go out, a page's closing handshake ``CLOSE_TIMEOUT``; a page
        that does not read (or a connection that never finished its opening handshake) is then cut off.

        :raises RuntimeError: if the thread still runs after ``timeout`` seconds
        """
        thread, loop, stop = self._thread, self._loop, self._stop
        if thread is None:
            return
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed in the meantime
                loop.call_soon_threadsafe(_resolve, stop)
        thread.join(timeout)
        if thread.is_alive():
            raise RuntimeError(f"the feedback server thread did not stop within {timeout} s")
        self._thread = None

    def remember_sent(self, connection: _Connection, step: int, action: int) -> None:
        """
        Note that the frame of ``step`` (where ``action`` was taken) is being sent to ``connection``: labels for it
        from that page are accepted. (The server calls it as it hands a feedback frame to a page's socket: a frame
        replaced before it went out is never remembered, and a page cannot label a frame it was never sent.)
        """
        connection.sent[int(step)] = int(action)
        while len(connection.sent) > self._sent_history:
            connection.sent.popitem(last=False)

    def publish_frame(self, message: dict[str, Any], sent: tuple[int, int] | None = None) -> None:
        """
        Send a frame to every page; an older frame a page has not received yet is dropped.

        :param message: the frame message
        :param sent: the (step, action) of a feedback frame: labels for it are accepted once it goes to a page
        """
        self._call(self._push_all, json.dumps(message, allow_nan=False), FRAME, sent)

    def publish_state(self, message: dict[str, Any]) -> None:
        """Send a state to every page; an older state a page has not received yet is dropped."""
        self._call(self._push_all, json.dumps(message, allow_nan=False), STATE, None)

    def broadcast(self, message: dict[str, Any]) -> None:
        """Send a message to every page (in order after what was sent before)."""
        self._call(self._push_all, json.dumps(message, allow_nan=False), MESSAGE, None)

    def send(self, connection: int, message: dict[str, Any], kind: str = MESSAGE, sent: tuple[int, int] | None = None) -> None:
        """Send a message to one page (ignored if it has gone); ``kind`` and ``sent`` as for ``publish_frame``."""
        self._call(self._push_one, connection, json.dumps(message, allow_nan=False), kind, sent)

    def count_rejected(self) -> None:
        with self._lock:
            self.rejected_messages += 1

    # --- the server thread ------------------------------------------------------------------------------------

    def _call(self, function: Any, *args: Any) -> None:
        loop = self._loop
        if loop is None or loop.is_closed() or not self._connections:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(function, *args)

    def _push_all(self, text: str, kind: str, sent: tuple[int, int] | None) -> None:
        for connection in list(self._connections.values()):
            connection.push(text, kind, sent)

    def _push_one(self, connection_id: int, text: str, kind: str, sent: tuple[int, int] | None) -> None:
        connection = self._connections.get(connection_id)
        if connection is not None:
            connection.push(text, kind, sent)

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as error:  # (handed to start())
            if not self._ready.is_set():
                if isinstance(error, OSError):
                    error = OSError(
                        error.errno,
                        f"the feedback server cannot listen on {self.host}:{self.requested_port} ({error.strerror}): "
                        f"port={self.requested_port} is in use or not allowed; port=0 picks a free one",
                    )
                self._error = error
            else:
                LOGGER.exception("the feedback server stopped")
        finally:
            self._ready.set()
            self._loop = None

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = self._loop.create_future()
        server: Server
        async with serve(
            self._handle,
            self.host,
            self.requested_port,
            process_request=self._process_request,
            max_size=64 * MAX_MESSAGE_BYTES,
            max_queue=16,
            open_timeout=OPEN_TIMEOUT,
            close_timeout=CLOSE_TIMEOUT,
            logger=LOGGER,
            server_header=None,
        ) as server:
            self.port = int(server.sockets[0].getsockname()[1])
            self._ready.set()
            await self._stop
            # What the pages have not received yet (the end of training) goes out first, for a short while
            deadline = time.monotonic() + FLUSH_TIMEOUT
            while any(c.outgoing for c in self._connections.values()) and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            server.close(close_connections=True)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(server.wait_closed()), CLOSE_TIMEOUT + 0.5)
            # A page that does not read, or a connection still in (or never starting) its opening handshake: cut off
            for connection in list(server.all_connections):
                connection.transport.abort()
            try:
                await asyncio.wait_for(asyncio.shield(server.wait_closed()), 2.0)
            except TimeoutError:
                LOGGER.warning("the feedback server's connections did not all close")

    def allowed_origins(self, host_header: str | None) -> set[str]:
        """
        The ``Origin`` values the websocket accepts: the server's own address (under the names it is reached by).
        """
        names = {self.host}
        if self.host in ("127.0.0.1", "localhost", "::1"):
            names |= {"127.0.0.1", "localhost", "::1"}
        # (an IPv6 address is bracketed in a URL)
        origins = {f"http://[{name}]:{self.port}" if ":" in name else f"http://{name}:{self.port}" for name in names}
        if self.host in WILDCARD_HOSTS and host_header:
            origins.add(f"http://{host_header}")
        return origins

    def _check_token(self, request: Request) -> tuple[bool, urllib.parse.SplitResult, dict[str, list[str]]]:
        url = urllib.parse.urlsplit(request.path)
        query = urllib.parse.parse_qs(url.query)
        given = query.get("token", [""])[0].encode("utf-8", "replace")
        return hmac.compare_digest(given, self.token.encode("ascii")), url, query

    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        valid, url, query = self._check_token(request)
        if not valid:
            return self._response(connection, http.HTTPStatus.FORBIDDEN, b"403 Forbidden: a valid token is needed\n")
        if url.path == "/ws":
            if len(self._connections) >= MAX_CONNECTIONS:
                self.count_rejected()
                return self._response(
                    connection, http.HTTPStatus.SERVICE_UNAVAILABLE, f"503: at most {MAX_CONNECTIONS} pages\n".encode()
                )
            origins = request.headers.get_all("Origin")  # (two Origin headers: a forged request, refused)
            hosts = request.headers.get_all("Host")
            host = hosts[0] if len(hosts) == 1 else None
            if len(origins) != 1 or origins[0] not in self.allowed_origins(host):
                self.count_rejected()
                return self._response(connection, http.HTTPStatus.FORBIDDEN, b"403 Forbidden: wrong Origin\n")
            try:
                check_trainer_name(query.get("trainer", [self.trainer])[0])
            except MessageError as error:
                return self._response(connection, http.HTTPStatus.BAD_REQUEST, f"{error}\n".encode())
            return None  # the websocket handshake goes on
        if url.path == "/check":  # why a page's websocket would be refused (the browser cannot read a refusal)
            reason = None
            if len(self._connections) >= MAX_CONNECTIONS:
                reason = f"{MAX_CONNECTIONS} pages already teach this training (the most at once): close one of them"
            else:
                try:
                    check_trainer_name(query.get("trainer", [self.trainer])[0])
                except MessageError as error:
                    reason = f"the address's trainer name is refused: {error}"
            body = json.dumps({"ok": reason is None, "reason": reason}).encode()
            return self._response(connection, http.HTTPStatus.OK, body, "application/json")
        if url.path not in STATIC_FILES:
            return self._response(connection, http.HTTPStatus.NOT_FOUND, b"404 Not Found\n")
        name, content_type = STATIC_FILES[url.path]
        body = (STATIC_DIR / name).read_bytes()
        if name == "index.html":
            body = body.replace(b"{{TOKEN}}", self.token.encode("ascii"))
        return self._response(connection, http.HTTPStatus.OK, body, content_type)

    @staticmethod
    def _response(
        connection: ServerConnection, status: http.HTTPStatus, body: bytes, content_type: str = "text/plain; charset=utf-8"
    ) -> Response:
        response = connection.respond(status, "")
        response.body = body
        headers = response.headers
        del headers["Content-Length"], headers["Content-Type"]
        headers["Content-Length"] = str(len(body))
        headers["Content-Type"] = content_type
        headers["Cache-Control"] = "no-store"
        headers["X-Content-Type-Options"] = "nosniff"
        headers["X-Frame-Options"] = "DENY"
        headers["Referrer-Policy"] = "no-referrer"
        headers["Content-Security-Policy"] = (
            "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
            "base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
        )
        return response

    async def _handle(self, websocket: ServerConnection) -> None:
        assert websocket.request is not None  # (set once the opening handshake, which precedes the handler, is done)
        query = urllib.parse.parse_qs(urllib.parse.urlsplit(websocket.request.path).query)
        trainer = check_trainer_name(query.get("trainer", [self.trainer])[0])
        connection = _Connection(next(self._ids), websocket, trainer, self.max_presses_per_second)
        self._connections[connection.id] = connection
        connection.push(json.dumps({"type": "hello", "connection": connection.id, "trainer": trainer, **self.hello}))
        sender = asyncio.create_task(self._send_loop(connection))
        self.events.put(ControlEvent(connection.id, "connected"))
        self.wake.set()
        try:
            async for raw in websocket:
                self._receive(connection, raw)
        except ConnectionClosed:
            pass
        finally:
            del self._connections[connection.id]
            sender.cancel()
            self.events.put(ControlEvent(connection.id, "disconnected"))
            self.wake.set()

    async def _send_loop(self, connection: _Connection) -> None:
        try:
            while True:
                await connection.wake.wait()
                connection.wake.clear()
                while connection.outgoing:
                    _, text, sent = connection.outgoing.popleft()
                    if sent is not None:  # a feedback frame handed to the socket: labels for its step are accepted
                        self.remember_sent(connection, *sent)
                    await connection.websocket.send(text)
        except (ConnectionClosed, asyncio.CancelledError):
            pass

    def _queue(self, event: "LabelEvent | ControlEvent") -> None:
        """A page's label or control for the training thread, unless ``MAX_QUEUED_EVENTS`` are waiting already."""
        if self.events.qsize() >= MAX_QUEUED_EVENTS:
            raise MessageError(f"the training is busy ({MAX_QUEUED_EVENTS} messages wait): message refused, send it again")
        self.events.put(event)

    def _receive(self, connection: _Connection, raw: str | bytes) -> None:
        try:
            try:
                message = parse_message(raw, self.n_actions)
            except MessageError:
                if not connection.limiter.allow():  # (a malformed message costs what a key press costs)
                    raise MessageError("too many messages") from None
                raise
            if message["type"] in CONTROL_TYPES:
                if not connection.control_limiter.allow():
                    raise MessageError(f"too many pause/resume/faster/slower (at most {MAX_CONTROLS_PER_SECOND:g} a second)")
                self._queue(ControlEvent(connection.id, message["type"]))
            else:
                if not connection.limiter.allow():
                    raise MessageError(f"too many key presses (at most {self.max_presses_per_second:g} a second)")
                taken = connection.sent.get(message["step"])  # (this loop's own thread: no lock)
                if taken is None:
                    raise MessageError(f"step {message['step']} was not shown on this page (or is too old): label refused")
                if message["type"] == "label" and message["action"] != taken:
                    raise MessageError(f"step {message['step']} took action {taken}, not {message['action']}: label refused")
                # The frames this page was sent (another's, or one from before a reconnection, is not credited)
                frames = tuple(
                    (step, appeared, replaced, connection.sent[step])
                    for step, appeared, replaced in message["frames"]
                    if step in connection.sent
                )
                self._queue(
                    LabelEvent(
                        connection=connection.id,
                        trainer=connection.trainer,
                        timestep=message["step"],
                        action=message["action"],
                        label=message.get("label", 1),
                        kind="critique" if message["type"] == "label" else "advice",
                        shown_at=message["shown_at"],
                        pressed_at=message["pressed_at"],
                        frames=frames,
                    )
                )
            self.wake.set()
        except MessageError as error:
            self.count_rejected()
            if connection.error_limiter.allow():
                connection.push(json.dumps({"type": "error", "message": str(error)}))
        except Exception as error:  # (a bug here must not end the connection or the server)
            self.count_rejected()
            LOGGER.exception("a message from the page could not be handled")
            if connection.error_limiter.allow():
                connection.push(json.dumps({"type": "error", "message": f"internal error: {type(error).__name__}"}))


def action_labels(names: Sequence[str] | None, n_actions: int) -> list[str]:
    """The name of each action: ``names`` if it names them all, else ``action 0`` .. ``action n-1``."""
    if names is not None:
        try:
            listed = [str(name) for name in names]
        except TypeError:
            listed = []
        if len(listed) == n_actions:
            return listed
    return [f"action {index}" for index in range(n_actions)]


def _resolve(future: asyncio.Future) -> None:
    """Resolve ``future`` with ``None`` unless it is done already."""
    if not future.done():
        future.set_result(None)
