"""Metrics to an MCAP file, one JSON-schema channel per topic; Foxglove and `mcap` read it.

    log = McapLogger("runs/x/metrics.mcap")
    log.log("train/update", {"loss/policy": 0.1, "global_step": 8192}, step=8192)
    log.close()

Resuming a run (`resume=True`) first copies the messages already in the file into the new one,
so a run killed and resumed keeps one complete log.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from mcap.reader import NonSeekingReader
from mcap.writer import Writer


def read_messages(path: str | Path) -> list[tuple[str, int, dict]]:
    """(topic, log_time_ns, message) of every readable message; a file cut short yields its prefix."""
    out = []
    try:
        # A linear read: make_reader's seeking reader looks for the footer first and raises on a
        # file whose writer was killed (no footer, no summary), which would lose every message.
        with open(path, "rb") as f:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                out.append((channel.topic, message.log_time, json.loads(message.data)))
    except Exception:   # a file cut short ends in a partial record: keep what was read before it
        pass
    return out


class McapLogger:
    def __init__(self, path: str | Path, resume: bool = False, flush_every: int = 50):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        old = read_messages(self.path) if resume and self.path.exists() else []
        self._tmp = self.path.with_name(self.path.name + ".writing")
        self._file = open(self._tmp, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="gcrl-dijkstra")
        self._channels: dict[str, int] = {}
        self._since_flush, self.flush_every = 0, flush_every
        for topic, t, msg in old:
            self._write(topic, msg, t)
        # Writer.flush() closes the chunk in progress; a plain file flush would leave the copied
        # messages in the writer's in-memory chunk (1 MiB), and a kill after the rename below
        # would then lose the whole earlier log.
        self._writer.flush()
        os.replace(self._tmp, self.path)   # the file is readable (without summary) from here on

    def _channel(self, topic: str, sample: dict) -> int:
        if topic not in self._channels:
            props = {k: {"type": "number"} if isinstance(v, (int, float)) else {} for k, v in sample.items()}
            schema = json.dumps({"type": "object", "title": topic, "properties": props}).encode()
            sid = self._writer.register_schema(name=topic.replace("/", "."), encoding="jsonschema", data=schema)
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                  schema_id=sid)
        return self._channels[topic]

    def _write(self, topic: str, data: dict, log_time_ns: int) -> None:
        self._writer.add_message(self._channel(topic, data), log_time=log_time_ns,
                                 data=json.dumps(data).encode(), publish_time=log_time_ns)

    def log(self, topic: str, data: dict) -> None:
        self._write(topic, data, time.time_ns())
        self._since_flush += 1
        if self._since_flush >= self.flush_every:
            self._writer.flush()   # ends the chunk, so a killed run keeps all but the last few messages
            self._since_flush = 0

    def flush(self) -> None:
        """End the chunk and hand it to the OS: every message logged so far survives a kill."""
        self._writer.flush()
        self._file.flush()
        self._since_flush = 0

    def close(self) -> None:
        if self._file is not None:
            self._writer.finish()
            self._file.close()
            self._file = None
