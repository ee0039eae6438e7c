"""The one interface every bag reader implements, and the records it yields.

A reader knows the topics of a log (name, message type, count) and streams its
messages as raw bytes; :meth:`BagReader.deserialize` turns one into a message
object using the type definitions of the log itself (plus ``--msg-dir``).
"""

from __future__ import annotations

import abc
from enum import StrEnum
from typing import TYPE_CHECKING, Any, NamedTuple, Self

if TYPE_CHECKING:
    from collections.abc import Collection, Generator
    from pathlib import Path
    from types import TracebackType

    from pipeline.io.readers.types import TypeRegistry


class BagFormat(StrEnum):
    """The log formats ``drift-data extract`` reads."""

    ROS1 = "ros1-bag"
    ROS2 = "ros2-folder"
    MCAP = "mcap"


class Topic(NamedTuple):
    """One topic of a log.

    Attributes:
        name: Topic name as recorded.
        msgtype: ROS message type, normalized to ``pkg/msg/Name``.
        msgcount: Number of messages on the topic.
        encoding: Message serialization: ``ros1``, ``cdr`` or what the log says.
    """

    name: str
    msgtype: str
    msgcount: int
    encoding: str


class RawMessage(NamedTuple):
    """One message as stored: its topic, log time (ns) and serialized bytes."""

    topic: str
    log_time_ns: int
    data: bytes | memoryview


def normalize_msgtype(name: str) -> str:
    """``sensor_msgs/PointCloud2`` -> ``sensor_msgs/msg/PointCloud2`` (ROS1 and ROS2 spellings)."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


class BagReader(abc.ABC):
    """A log opened for reading; use as a context manager.

    Subclasses detect nothing: :func:`pipeline.io.readers.open_bag` picks the class.
    """

    format: BagFormat

    def __init__(self, path: Path, types: TypeRegistry) -> None:
        self.path = path
        self.types = types
        # Problems found while reading that did not stop it (truncation, corrupt records).
        self.warnings: list[str] = []

    @property
    @abc.abstractmethod
    def topics(self) -> dict[str, Topic]:
        """All topics of the log by name."""

    @abc.abstractmethod
    def content_files(self) -> list[Path]:
        """The files whose bytes define the log (hashed into the bag id)."""

    @abc.abstractmethod
    def messages(self, topics: Collection[str] | None = None) -> Generator[RawMessage, None, None]:
        """Stream raw messages of ``topics`` (all when None) in stored order.

        Raises:
            BagFormatError: The log cannot be read past some point and no prefix is usable.
        """

    def deserialize(self, msg: RawMessage) -> Any:
        """Decode one message with the log's own type definitions.

        Raises:
            MissingTypesError: The message type has no definition.
            BagFormatError: The bytes do not decode as that type.
        """
        topic = self.topics[msg.topic]
        return self.types.deserialize(msg.data, topic.msgtype, topic.encoding, where=self.path)

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release files held open."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
