"""Optional live view: a Foxglove WebSocket server (foxglove-sdk) streaming the visual
channels (foxglove.Grid / SceneUpdate / FrameTransform) while a run is live.

The messages are the very bytes the recorder writes to the MCAP ``viz/`` channels, so the
live view and the log look the same. Needs the optional ``foxglove-sdk`` package.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from cp_schemas.errors import Unavailable

from . import visuals as fx

if TYPE_CHECKING:  # foxglove-sdk is optional: imported only when a live view starts
    from foxglove import Channel

log = logging.getLogger("cp-record")


class LiveViewUnavailable(Unavailable, RuntimeError):
    """The live Foxglove view cannot start (foxglove-sdk server missing or port taken)."""


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return (host or default_host), int(port)


class LiveView:
    """Serves the visual channels on ws://HOST:PORT for the Foxglove app (Open connection ->
    Foxglove WebSocket)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "cp-hybrid") -> None:
        try:
            import foxglove as sdk
        except ImportError as err:  # pragma: no cover - depends on the environment
            raise LiveViewUnavailable("the live view needs foxglove-sdk: pip install foxglove-sdk") from err
        self._sdk = sdk
        self._ctx = sdk.Context()
        self.server = sdk.start_server(name=name, host=host, port=port, context=self._ctx)
        self.port = self.server.port
        self._channels: dict[str, Channel] = {}
        log.info("Foxglove live view on ws://%s:%d", host, self.port)

    def log(self, topic: str, schema_name: str, data: bytes, log_time_ns: int, encoding: str = "json") -> None:
        """``encoding``: ``json`` (JSON Schema of ``schema_name``) or ``protobuf`` (grids)."""
        ch = self._channels.get(topic)
        if ch is None:
            if encoding == "protobuf":
                from .grid_store import schema_bytes

                schema = self._sdk.Schema(name=schema_name, encoding="protobuf", data=schema_bytes())
            else:
                schema = self._sdk.Schema(name=schema_name, encoding="jsonschema", data=fx.schema_bytes(schema_name))
            ch = self._sdk.Channel(topic, schema=schema, message_encoding=encoding, context=self._ctx)
            self._channels[topic] = ch
        ch.log(data, log_time=log_time_ns)

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception:
            pass
