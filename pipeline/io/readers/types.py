"""Message type definitions of one log, registered lazily into rosbags typestores.

Definitions come from the log itself (ROS1 connection headers, ROS2 metadata or
MCAP schemas). A ROS2 log that lacks them falls back to the standard ROS2
types plus the ``.msg`` files of ``--msg-dir``. Registration happens on the
first message of a type, so a log full of types we never decode costs nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rosbags.typesys import (
    Stores,
    TypesysError,
    get_types_from_idl,
    get_types_from_msg,
    get_typestore,
)

from pipeline.errors import BagFormatError, InputNotFoundError, MissingTypesError
from pipeline.io.readers.base import normalize_msgtype

if TYPE_CHECKING:
    from pathlib import Path

    from rosbags.typesys.store import Typestore

# Serializations we can decode; anything else in a log is reported, not guessed at.
ROS1 = "ros1"
CDR = "cdr"
KNOWN_ENCODINGS = (ROS1, CDR)

MSG = "msg"
IDL = "idl"
_IDL_SEPARATOR = "=" * 80 + "\n"


def _parse(fmt: str, text: str, name: str) -> dict[str, Any]:
    if fmt == IDL:
        if text.startswith(f"{_IDL_SEPARATOR}IDL: "):
            typs: dict[str, Any] = {}
            for block in text.split(_IDL_SEPARATOR)[1:]:
                typs.update(get_types_from_idl(block.split("\n", 1)[1]))
            return typs
        return dict(get_types_from_idl(text))
    return dict(get_types_from_msg(text, name))


def _short(err: BaseException) -> str:
    """The first line of an error (rosbags' parser errors quote the whole definition)."""
    lines = str(err).strip().splitlines()
    return f"{type(err).__name__}: {lines[0] if lines else ''}"


def load_msg_dir(msg_dir: Path) -> dict[str, Any]:
    """Parse every ``.msg`` file under ``msg_dir`` (``<pkg>/msg/<Name>.msg``, ``<pkg>/<Name>.msg``).

    Raises:
        InputNotFoundError: ``msg_dir`` is not a folder.
        MissingTypesError: A definition does not parse.
    """
    if not msg_dir.is_dir():
        raise InputNotFoundError(
            f"{msg_dir}: --msg-dir is not a folder; pass a folder of .msg files"
        )
    typs: dict[str, Any] = {}
    for path in sorted(msg_dir.rglob("*.msg")):
        pkg = path.parent.parent.name if path.parent.name == "msg" else path.parent.name
        name = f"{pkg}/msg/{path.stem}"
        try:
            typs.update(get_types_from_msg(path.read_text(), name))
        except Exception as err:  # rosbags' parser raises several types on bad text
            raise MissingTypesError(
                f"{path}: cannot parse message definition ({_short(err)}); fix or remove the file"
            ) from err
    return typs


class TypeRegistry:
    """Type definitions of one log and the typestores that decode its messages."""

    def __init__(self, msg_dir: Path | None = None) -> None:
        # msgtype -> (format, text) as embedded in the log
        self.defs: dict[str, tuple[str, str]] = {}
        self.msg_dir = msg_dir
        self._stores: dict[str, Typestore] = {}
        self._failed: dict[str, str] = {}
        self._ready: dict[tuple[str, str], Typestore] = {}

    def add(self, msgtype: str, fmt: str, text: str) -> None:
        """Remember the log's definition of ``msgtype`` (first one wins)."""
        if text:
            self.defs.setdefault(normalize_msgtype(msgtype), (fmt, text))

    def _store(self, key: str) -> Typestore:
        store = self._stores.get(key)
        if store is None:
            if key == "default":
                store = get_typestore(Stores.LATEST)
                if self.msg_dir is not None:
                    try:
                        store.register(load_msg_dir(self.msg_dir))
                    except TypesysError as err:
                        raise MissingTypesError(
                            f"{self.msg_dir}: the --msg-dir definitions do not load "
                            f"({_short(err)}); fix the .msg files"
                        ) from err
                from pipeline.io.packets import VELODYNE_MSGS

                for name, text in VELODYNE_MSGS.items():  # driver types bags often lack
                    if name not in store.fielddefs:
                        store.register(dict(get_types_from_msg(text, name)))
            else:
                store = get_typestore(Stores.EMPTY)
            self._stores[key] = store
        return store

    def _resolve(self, msgtype: str, encoding: str, where: Path) -> Typestore:
        key = (msgtype, encoding)
        store = self._ready.get(key)
        if store is None:
            store = self._find(msgtype, encoding, where)
            try:
                store.get_msgdef(msgtype)  # builds the decoder: fails on undefined sub-types
            except Exception as err:  # rosbags raises KeyError/TypesysError here
                self._failed[msgtype] = (
                    f"{where}: missing type definitions: {msgtype} uses a type with no "
                    f"definition ({_short(err)}); pass --msg-dir DIR with its .msg files"
                )
                raise MissingTypesError(self._failed[msgtype]) from err
            self._ready[key] = store
        return store

    def _find(self, msgtype: str, encoding: str, where: Path) -> Typestore:
        if encoding == ROS1:
            key = ROS1
        elif msgtype in self.defs:
            key = CDR
        else:
            key = "default"
        store = self._store(key)
        if msgtype in store.fielddefs:
            return store
        if msgtype in self._failed:
            raise MissingTypesError(self._failed[msgtype])
        if key == "default":
            hint = (
                f"the log has no definition of {msgtype} and it is not a standard ROS 2 type; "
                "pass --msg-dir DIR with its .msg files (DIR/<pkg>/msg/<Name>.msg)"
            )
            if self.msg_dir is not None:
                hint = (
                    f"{msgtype} is neither in the log, the standard types nor "
                    f"--msg-dir {self.msg_dir}"
                )
            self._failed[msgtype] = f"{where}: missing type definitions: {hint}"
            raise MissingTypesError(self._failed[msgtype])
        fmt, text = self.defs.get(msgtype, (MSG, ""))
        if not text:
            self._failed[msgtype] = (
                f"{where}: missing type definitions: no definition of {msgtype} in the log; "
                "pass --msg-dir DIR with its .msg files"
            )
            raise MissingTypesError(self._failed[msgtype])
        try:
            store.register(_parse(fmt, text, msgtype))
        except Exception as err:  # parser and code generator raise several types
            self._failed[msgtype] = (
                f"{where}: the log's definition of {msgtype} does not parse ({_short(err)}); "
                "pass --msg-dir DIR with a correct .msg file"
            )
            raise MissingTypesError(self._failed[msgtype]) from err
        return store

    def deserialize(
        self, data: bytes | memoryview, msgtype: str, encoding: str, where: Path
    ) -> Any:
        """Decode ``data`` of ``msgtype`` serialized as ``encoding``.

        Raises:
            BagFormatError: Unknown serialization, or bytes that do not decode.
            MissingTypesError: No definition of ``msgtype``.
        """
        if encoding not in KNOWN_ENCODINGS:
            raise BagFormatError(
                f"{where}: unknown serialization format {encoding!r} for {msgtype}; "
                f"only {', '.join(KNOWN_ENCODINGS)} logs can be read; re-record or convert the log"
            )
        store = self._resolve(msgtype, encoding, where)
        try:
            if encoding == ROS1:
                return store.deserialize_ros1(data, msgtype)
            return store.deserialize_cdr(data, msgtype)
        except Exception as err:  # corrupt bytes surface as many exception types
            raise BagFormatError(
                f"{where}: a {msgtype} message does not decode ({_short(err)}); the log is corrupt"
            ) from err
