"""Typed per-stage configuration loaded from a section of params.yaml."""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pipeline.errors import BagFormatError, InputNotFoundError, ParamsError

T = TypeVar("T")

DEFAULT_PARAMS = Path("params.yaml")
#: the project's own params.yaml: a command run where there is none (and no --params)
#: reads it, so that its values are the defaults everywhere (docs/DECISIONS.md)
SHIPPED_PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
_announced: set[str] = set()


def _announce(message: str) -> None:
    """One stderr line per process and message (every section read would repeat it)."""
    if message not in _announced:
        _announced.add(message)
        import sys

        sys.stderr.write(message + "\n")


#: the top-level names of params.yaml: one section per stage, plus the bag list and the
#: robot profile's name (pipeline/robot.py)
SECTIONS = (
    "bags",
    "robot",
    "executor",
    "simulate",
    "extract",
    "register",
    "map",
    "label",
    "split",
    "shard",
    "challenge",
    "metrics",
    "train",
    "eval",
    "plan",
    "report",
)


class Section(dict[str, Any]):
    """A params mapping that knows where it came from (``params.yaml: register``), so a
    wrong key in it can be reported by file and dotted name."""

    def __init__(self, values: dict[str, Any] | None = None, where: str = "params.yaml") -> None:
        super().__init__(values or {})
        self.where = where


def did_you_mean(name: str, known: typing.Iterable[str]) -> str:
    """``; did you mean X?`` for the closest known name, or ``; known: a, b, c``."""
    known = sorted(known)
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    if close:
        return f"; did you mean {close[0]}?"
    return f"; known: {', '.join(known)}"


def _where(section: Any, fallback: str) -> str:
    return str(getattr(section, "where", fallback))


def load_params(path: Path | None = None) -> dict[str, Any]:
    """Read params.yaml (``path``, else ./params.yaml).

    The robot profile that ``robot:`` names is applied: its values appear in the sections
    that use them (:func:`pipeline.robot.apply`).

    Without either, the shipped params.yaml is read, and the command says so on stderr;
    where the package has none beside it (an installed wheel), every key takes its
    built-in default, which is said too.
    """
    p = Path(path) if path is not None else DEFAULT_PARAMS
    if not p.exists():
        if path is not None:
            raise InputNotFoundError(f"{p}: params file not found; pass an existing --params file")
        if not SHIPPED_PARAMS.is_file():
            _announce(
                "params: no params.yaml here and none shipped; every key at its built-in default"
            )
            return {}
        p = SHIPPED_PARAMS
        _announce(
            f"params: no params.yaml here; read the shipped defaults, {p} (pass --params FILE)"
        )
    if p.is_dir():
        raise ParamsError(f"{p}: is a folder; pass the params.yaml file itself")
    data = read_mapping(p, "sections at the top level")
    for name in data:
        if name not in SECTIONS:
            raise ParamsError(
                f"{p}: {name}: unknown section{did_you_mean(str(name), SECTIONS)} "
                "(fix or remove it)"
            )
    from pipeline import robot

    return robot.apply({k: _wrap(v, f"{p}: {k}") for k, v in data.items()}, p)


def read_mapping(path: Path, what: str) -> dict[str, Any]:
    """A YAML file that must hold one mapping (params.yaml, a robot profile).

    Raises:
        BagFormatError: not valid YAML, or not a mapping (``expected a mapping of WHAT``).
    """
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except yaml.YAMLError as err:
        raise BagFormatError(f"{path}: not valid YAML ({err}); fix the file") from err
    if not isinstance(data, dict):
        raise BagFormatError(f"{path}: expected a mapping of {what}")
    return data


def _wrap(value: Any, where: str) -> Any:
    """Mappings (at any depth) as :class:`Section` s that know their dotted name."""
    if not isinstance(value, dict):
        return value
    return Section({k: _wrap(v, f"{where}.{k}") for k, v in value.items()}, where)


def from_section(
    cls: type[T],
    section: dict[str, Any] | None,
    *,
    other_keys: typing.Collection[str] = (),
    **overrides: Any,
) -> T:
    """Build dataclass ``cls`` from a params section, checking it.

    Nested dataclass fields are built recursively. ``overrides`` whose value is None are
    ignored, so CLI flags left unset keep the params value. ``other_keys`` are keys of
    the section that another reader takes (left alone here).

    Raises:
        ParamsError: a key ``cls`` has no field for, or a value of the wrong type; the
            message names the file and the dotted key when ``section`` is a
            :class:`Section` (what :func:`section` and :func:`load_params` return).
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    where = _where(section, cls.__name__)
    values = dict(section or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in values:
        if key not in fields and key not in other_keys:
            raise ParamsError(
                f"{where}.{key}: unknown key{did_you_mean(str(key), [*fields, *other_keys])}"
            )
    values.update({k: v for k, v in overrides.items() if v is not None})
    hints = _type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, field in fields.items():
        if name not in values:
            continue
        value = values[name]
        sub = _resolve_dataclass(cls, field.type)
        if sub is not None and isinstance(value, dict):
            value = from_section(sub, Section(value, f"{where}.{name}"))
        elif name in hints and not _type_ok(value, hints[name]):
            raise ParamsError(
                f"{where}.{name}: expected {_type_name(hints[name])}, got {value!r}; fix the value"
            )
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ValueError as err:  # a value the config's own __post_init__ cannot take
        raise ParamsError(f"{where}: {err}; fix the value") from err


def _type_hints(cls: type) -> dict[str, Any]:
    """``cls``'s resolved field annotations ({} where a name cannot be resolved)."""
    try:
        return typing.get_type_hints(cls)
    except Exception:  # a hint we cannot resolve is not checked
        return {}


def _type_ok(value: Any, hint: Any) -> bool:
    """Whether a YAML value fits a field annotation (ints pass for floats; unknown
    annotations pass)."""
    if hint is Any:
        return True
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in args)
    if origin is typing.Literal:
        return value in args
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is str or hint is Path:
        return isinstance(value, str)
    if origin in (list, tuple, typing.Sequence) or hint in (list, tuple):
        inner = [a for a in args if a is not Ellipsis]
        if isinstance(value, str) and inner == [str]:
            return True  # "a,b": the readers of string lists split commas
        if not isinstance(value, list | tuple):
            return False
        return len(inner) != 1 or all(_type_ok(v, inner[0]) for v in value)
    if origin is dict or hint is dict:
        return isinstance(value, dict)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return isinstance(value, dict)
    if isinstance(hint, type) and issubclass(hint, str):  # str enums: the value is checked later
        return isinstance(value, str)
    return True


def _type_name(hint: Any) -> str:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        names = [_type_name(a) for a in args if a is not type(None)]
        text = " or ".join(names)
        return f"{text} or null" if type(None) in args else text
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (list, tuple, typing.Sequence):
        inner = [a for a in args if a is not Ellipsis]
        return f"a list of {_type_name(inner[0])}" if len(inner) == 1 else "a list"
    if hint is type(None):
        return "null"
    if hint is float:
        return "a number"
    if hint is int:
        return "an integer"
    if hint is bool:
        return "true or false"
    if hint is str or hint is Path:
        return "a string"
    if origin is dict or hint is dict:
        return "a mapping"
    return getattr(hint, "__name__", str(hint))


def _resolve_dataclass(owner: type, ftype: Any) -> type | None:
    if isinstance(ftype, str):
        import sys

        module = sys.modules[owner.__module__]
        ftype = getattr(module, ftype, None)
    if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
        return ftype
    return None


def section(name: str, path: Path | None = None) -> dict[str, Any]:
    """One section of params.yaml (empty when absent), as a :class:`Section`."""
    value = load_params(path).get(name, {})
    where = f"{Path(path) if path is not None else DEFAULT_PARAMS}: {name}"
    return value if isinstance(value, Section) else Section({}, where)


def as_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)
