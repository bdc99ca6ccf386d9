"""The live view: a Foxglove WebSocket server (foxglove-sdk) on 127.0.0.1 relaying the Zenoh topics.

:class:`LiveView` subscribes to ``catavs/**`` (or ``topics``) on the router at
``tcp/127.0.0.1:<port>`` and logs every sample to a Foxglove channel of the same topic, with the
recordings' schemas (schema encoding ``jsonschema`` generated from the pydantic models, message
encoding ``json``; binary images become their JSON with standard base64 ``data``, as in
recordings). It also derives, per robot, what a viewer needs to see the servo
(:mod:`catavs.view.scene`): ``catavs/<robot>/view/{tf,scene,annotations,calibration}``.

So that a viewer never slows the loop:

* the relay is its own process (or thread) with its own Zenoh session, a subscriber through a
  bounded FIFO channel drained by one worker thread (never work inside a Zenoh callback): the
  loop's publishers are not blocked by it, as they are not by the recorder;
* images are forwarded at most ``image_rate_hz`` per topic and scaled by ``image_scale``
  (JPEG re-encoded at ``jpeg_quality``; raw images resized), and the annotations are computed and
  scaled for the forwarded frames only;
* other topics go out at most ``max_rate_hz`` each (default 30 Hz; None: all), the annotations
  with each forwarded image;
* nothing is encoded for a channel no client subscribed to (``Channel.has_sinks``);
* the worker thread runs at niceness ``nice`` (default 10): on a busy machine the loop's processes
  get the CPU first.

The server binds 127.0.0.1 only (``host`` is not an option). :func:`run_view` runs one until
SIGINT/SIGTERM or a stop event.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
from collections import Counter

import zenoh

from catavs.errors import CatavsError
from catavs.recording.topics import ROBOTS
from catavs.runtime.config import loopback, zenoh_config
from catavs.runtime.wire import BINARY, JSON, decode_any, parse_encoding
from catavs.schemas.base import Message
from catavs.schemas.generate import schema_json
from catavs.schemas.runtime import MESSAGE_REGISTRY

from .images import scale_annotations, scale_calibration, scale_image
from .messages import VIEW_MESSAGES
from .scene import SceneBuilder

__all__ = ["HOST", "LiveView", "run_view"]

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
"""The only address the server binds."""

_IMAGE_SCHEMAS = ("foxglove.CompressedImage", "foxglove.RawImage")
_KNOWN = {**MESSAGE_REGISTRY, **VIEW_MESSAGES}


def _schema(cls: type[Message]):
    import foxglove

    data = json.dumps(schema_json(cls), separators=(",", ":")).encode("utf-8")
    return foxglove.Schema(name=cls.SCHEMA_NAME, encoding="jsonschema", data=data)


class LiveView:
    """Relays the router at ``tcp/127.0.0.1:<connect_port>`` to a Foxglove WebSocket server on
    ``127.0.0.1:<port>`` (0: any free port; :attr:`port` says which). A context manager."""

    def __init__(self, connect_port: int, *, port: int = 8765, namespace: str | None = None,
                 topics: list[str] | None = None, image_rate_hz: float = 10.0, image_scale: float = 0.5,
                 jpeg_quality: int = 75, fifo_capacity: int = 256, config: zenoh.Config | None = None,
                 name: str = "catavs", scenarios: list | None = None, max_rate_hz: float | None = 30.0,
                 nice: int = 10) -> None:
        if not image_rate_hz > 0:
            raise CatavsError(f"image rate must be > 0 Hz (got {image_rate_hz})")
        if not 0.05 <= image_scale <= 1.0:
            raise CatavsError(f"image scale must be in [0.05, 1] (got {image_scale})")
        self._config = config if config is not None else zenoh_config(
            "client", connect=[loopback(connect_port)], namespace=namespace)
        self._topics = [zenoh.KeyExpr(t) for t in topics] if topics else None
        self._requested_port = port
        self.image_period_s, self.image_scale, self.jpeg_quality = 1.0 / image_rate_hz, image_scale, jpeg_quality
        self._capacity, self._name = fifo_capacity, name
        if max_rate_hz is not None and not max_rate_hz > 0:
            raise CatavsError(f"max rate must be > 0 Hz (got {max_rate_hz})")
        self._min_period_s = 0.0 if max_rate_hz is None else 1.0 / max_rate_hz
        self._last_sent: dict[str, float] = {}
        self._nice = int(nice)
        self.counters: Counter[str] = Counter()
        self._channels: dict[str, object] = {}
        self._builders: dict[str, SceneBuilder] = {}
        self._last_image: dict[str, float] = {}
        self._forwarded_t: dict[str, int] = {}
        self._context = self._server = self._session = self._sub = None
        self._thread: threading.Thread | None = None
        for scenario in scenarios or ():  # a view started after the run began has missed sim/scenario
            self.preload(scenario)

    def preload(self, scenario) -> None:
        """Give the scene builder of ``scenario``'s robot its scenario (as if sim/scenario came)."""
        from catavs import __version__
        from catavs.runner.robots import robot_of
        from catavs.scenario import scenario_to_json
        from catavs.schemas import ScenarioMessage

        robot = robot_of(scenario)
        builder = self._builders.setdefault(robot, SceneBuilder(robot))
        builder.feed("sim/scenario", ScenarioMessage(scenario_json=scenario_to_json(scenario), name=scenario.name,
                                                     catavs_version=__version__, seed=scenario.seed,
                                                     feature_mode=scenario.features.mode))

    @property
    def port(self) -> int:
        """The port the WebSocket server listens on."""
        return self._server.port if self._server is not None else self._requested_port

    def __enter__(self) -> LiveView:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def start(self) -> None:
        """Start the WebSocket server, open the session, subscribe, start the worker."""
        import foxglove

        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=self._name, host=HOST, port=self._requested_port,
                                                 context=self._context)
        except Exception as exc:  # the SDK raises its own error type for a port in use
            raise CatavsError(f"cannot start the Foxglove server on {HOST}:{self._requested_port}: {exc}") from None
        from .scene import view_topics

        for robot in ROBOTS:  # advertised from the start: a viewer sees them at once
            topics = view_topics(robot)
            for topic, schema_name in ((topics.tf, "foxglove.FrameTransforms"), (topics.scene, "foxglove.SceneUpdate"),
                                       (topics.annotations, "foxglove.ImageAnnotations"),
                                       (topics.calibration, "foxglove.CameraCalibration")):
                self._channel(topic, VIEW_MESSAGES[schema_name])
        try:
            self._session = zenoh.open(self._config)
            self._sub = self._session.declare_subscriber("catavs/**", zenoh.handlers.FifoChannel(self._capacity))
            self._thread = threading.Thread(target=self._loop, name="catavs-view", daemon=True)
            self._thread.start()
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        """Stop receiving, the worker and the server; close the session; idempotent."""
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._session is not None:
            self._session.close()
            self._session = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    # ------------------------------------------------------------------ relay
    def _loop(self) -> None:
        try:  # the relay yields the CPU to the loop's processes (Linux: niceness is per thread)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self._nice)
        except (AttributeError, OSError):
            pass
        for sample in self._sub.handler:  # ends once the subscriber is undeclared and drained
            key = sample.key_expr
            if self._topics is not None and not any(t.intersects(key) for t in self._topics):
                continue
            try:
                self.relay(str(key), str(sample.encoding), sample.payload.to_bytes())
            except Exception as exc:  # one bad sample never stops the view
                self.counters[f"error:{type(exc).__name__}"] += 1
                if sum(v for k, v in self.counters.items() if k.startswith("error:")) <= 10:
                    log.warning("view: cannot relay a message on %s: %s: %s", key, type(exc).__name__, exc)

    def _channel(self, topic: str, cls: type[Message]):
        channel = self._channels.get(topic)
        if channel is None:
            import foxglove

            channel = self._channels[topic] = foxglove.Channel(
                topic, schema=_schema(cls), message_encoding="json", context=self._context,
                metadata={"schema_version": str(cls.SCHEMA_VERSION)})
        return channel

    def _due(self, topic: str) -> bool:
        """At most ``max_rate_hz`` messages per topic (the loop runs faster than a viewer needs)."""
        now = time.monotonic()
        if now - self._last_sent.get(topic, -1e9) < self._min_period_s:
            self.counters["rate_limited"] += 1
            return False
        self._last_sent[topic] = now
        return True

    def _log(self, topic: str, cls: type[Message], data: bytes) -> None:
        if not self._due(topic):
            return
        self._channel(topic, cls).log(data)
        self.counters["sent"] += 1

    def relay(self, topic: str, encoding: str, payload: bytes) -> None:
        """Forward one sample (and what it implies) to the subscribed clients."""
        self.counters["received"] += 1
        mime, tag = parse_encoding(encoding)
        name, _, version = (tag or "").rpartition("/")
        cls = _KNOWN.get(name)
        if cls is None or version != str(cls.SCHEMA_VERSION) or mime not in (JSON, BINARY):
            self.counters["unknown_schema"] += 1
            return
        parts = topic.split("/", 2)
        robot, kind = (parts[1], parts[2]) if len(parts) == 3 and parts[0] == "catavs" else (None, "")
        channel = self._channel(topic, cls)
        if name in _IMAGE_SCHEMAS:
            self._relay_image(topic, channel, cls, encoding, payload, robot)
            return
        wants = channel.has_sinks()
        message = None
        if robot is not None and robot in ROBOTS:
            builder = self._builders.get(robot)
            if builder is None:
                builder = self._builders[robot] = SceneBuilder(robot)
            if kind in ("sim/scenario", "camera/info", "sim/pose", "sim/state", "tracker/sites",
                          "tracker/dots", "controller/features"):
                message = decode_any(payload, encoding, {tag: cls})
                # annotations only for the frames forwarded (same timestamp as the image)
                if kind != "controller/features" or self._forwarded_t.get(robot) == message.timestamp.to_ns():
                    self._derived(builder, kind, message)
        if wants:
            if mime == JSON:
                self._log(topic, cls, payload)
            else:
                message = message or decode_any(payload, encoding, {tag: cls})
                self._log(topic, cls, message.model_dump_json().encode("utf-8"))

    def _derived(self, builder: SceneBuilder, kind: str, message: Message) -> None:
        for topic, out in builder.feed(kind, message):
            self._send(topic, out)

    def _send(self, topic: str, out: Message) -> None:
        """Log a derived message (images' pixel coordinates scaled like the images)."""
        channel = self._channel(topic, type(out))
        if not channel.has_sinks() or (out.SCHEMA_NAME != "foxglove.ImageAnnotations" and not self._due(topic)):
            return
        if out.SCHEMA_NAME == "foxglove.ImageAnnotations":
            data = scale_annotations(out.model_dump(mode="json"), self.image_scale, decimals=1)
            payload = json.dumps(data, separators=(",", ":")).encode("utf-8")
        elif out.SCHEMA_NAME == "foxglove.CameraCalibration":
            payload = json.dumps(scale_calibration(out.model_dump(mode="json"), self.image_scale)).encode("utf-8")
        else:
            payload = out.model_dump_json().encode("utf-8")
        channel.log(payload)
        self.counters["sent"] += 1
        self.counters["derived"] += 1


    def _relay_image(self, topic, channel, cls, encoding: str, payload: bytes, robot: str | None) -> None:
        now = time.monotonic()
        if now - self._last_image.get(topic, -1e9) < self.image_period_s:
            self.counters["image_throttled"] += 1
            return
        if not channel.has_sinks() and not (robot and self._channel(f"catavs/{robot}/view/annotations",
                                                                    VIEW_MESSAGES["foxglove.ImageAnnotations"]).has_sinks()):
            return
        self._last_image[topic] = now
        message = decode_any(payload, encoding, {parse_encoding(encoding)[1]: cls})
        if robot is not None:  # the features of this frame carry the image's timestamp
            self._forwarded_t[robot] = message.timestamp.to_ns()
        scaled = scale_image(message, self.image_scale, self.jpeg_quality)
        if channel.has_sinks():
            self._log(topic, cls, scaled.model_dump_json().encode("utf-8"))
        builder = self._builders.get(robot) if robot is not None else None
        if builder is not None and builder.has_camera:  # with each frame: a viewer may join at any time
            self._send(builder.topics.calibration, builder.calibration(message.timestamp))


def run_view(connect_port: int, stop_event: threading.Event | None = None, *, on_start=None, **options) -> dict:
    """Run a :class:`LiveView` until SIGINT/SIGTERM (or ``stop_event``); returns its counters.
    ``on_start(view)`` is called once the server listens. Signal handlers are installed only from
    the main thread, and restored on return."""
    stop_event = stop_event if stop_event is not None else threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, lambda *_: stop_event.set())
    try:
        with LiveView(connect_port, **options) as view:
            if on_start is not None:
                on_start(view)
            while not stop_event.wait(0.5):
                pass
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return dict(view.counters)

