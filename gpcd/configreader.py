"""Validated reading of YAML mappings: every key checked where it is read, unknown keys refused.

In the manner of Klipper's config reader: a :class:`Section` hands out typed values with their
bounds and remembers which keys it handed out, so :meth:`Section.finish` can name any key nobody
asked for (a typo such as ``controler``). Errors name the file and the dotted key.
"""

from __future__ import annotations

import math
import re
import reprlib
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import yaml

from gpcd.errors import GpcdError

T = TypeVar("T")

MAX_CONFIG_BYTES = 1 << 20
"""A config file larger than 1 MiB is refused unread (the packaged ones are under 10 kB)."""
MAX_VALUES = 10_000
"""At most this many values (mappings, lists, scalars) in a document, aliases expanded: a
config has a few hundred; a 338-byte "billion laughs" of aliases would have 10⁹."""
MAX_DEPTH = 32
"""Mappings and lists nested at most this deep (a config nests 4 levels)."""
MAX_INT_DIGITS = 30
"""An integer written with more characters (digits, or 0x… / 0b…) is refused before Python
converts it (a 64-bit one has 20 digits)."""


class YamlLimit(yaml.MarkedYAMLError):
    """A document beyond one of the bounds above: refused by its line, before it is expanded."""


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads ``1e-3`` and ``2.5e3`` as floats, within bounds.

    PyYAML follows YAML 1.1, where a float needs a dot and a signed exponent, so ``period_s: 1e-3``
    would arrive as the string '1e-3' and be refused as "not a number". A key written twice in
    one mapping is refused by its line: PyYAML would silently keep the last one. The composer
    counts every value as it arrives, an alias as the whole of its anchor's value, and refuses
    a document beyond :data:`MAX_VALUES` values or :data:`MAX_DEPTH` levels (:class:`YamlLimit`)
    before anything walks the expanded tree; integers beyond :data:`MAX_INT_DIGITS` digits are
    refused before they are converted.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._values = 0
        self._sizes: dict[int, int] = {}  # id(node) → its value count, aliases expanded

    def _count(self, n: int, mark: Any) -> None:
        self._values += n
        if self._values > MAX_VALUES:
            raise YamlLimit(None, None, f"more than {MAX_VALUES} values (an alias counts all "
                            "of its anchor's)", mark)

    def compose_node(self, parent: Any, index: Any) -> Any:
        mark = self.peek_event().start_mark
        if self.check_event(yaml.AliasEvent):
            node = super().compose_node(parent, index)
            size = self._sizes.get(id(node))
            if size is None:  # the anchor is still open: its value would contain itself
                raise YamlLimit(None, None, "an alias inside its own anchor", mark)
            self._count(size, mark)
            return node
        self._count(1, mark)
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise YamlLimit(None, None, f"nested deeper than {MAX_DEPTH} levels", mark)
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        if isinstance(node, yaml.SequenceNode):
            children = node.value
        elif isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        else:
            children = []
        self._sizes[id(node)] = 1 + sum(self._sizes[id(child)] for child in children)
        return node

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        text = self.construct_scalar(node)
        if len(text.lstrip("+-").replace("_", "")) > MAX_INT_DIGITS:
            raise YamlLimit(None, None, f"an integer of more than {MAX_INT_DIGITS} digits",
                            node.start_mark)
        value: int = super().construct_yaml_int(node)
        return value

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[str] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # "<<: *anchor" is flattened by the base class
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, str):  # other keys are refused later, by Section
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {_show(key)}", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` with exponent-only floats, within the bounds of :class:`_Loader`
    (:class:`YamlLimit`), and :data:`MAX_CONFIG_BYTES` characters at most."""
    if len(text) > MAX_CONFIG_BYTES:
        raise YamlLimit(None, None, f"larger than {MAX_CONFIG_BYTES} bytes", None)
    return yaml.load(text, Loader=_Loader)  # safe: _Loader is a SafeLoader


class ConfigError(GpcdError, ValueError):
    """A configuration a user can fix: printed as one line, exit status 2."""

    exit_status = 2

    def __init__(self, source: str, key: str, reason: str) -> None:
        self.source = source
        self.key = key
        self.reason = reason
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {reason}")

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str, str]]:
        # Exceptions unpickle from self.args (the one message): rebuild from the three parts, so
        # a ConfigError raised in a worker process comes back whole.
        return (type(self), (self.source, self.key, self.reason))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_finite_number(value: Any) -> bool:
    """A finite int or float; an int too large for a float (YAML allows 400 digits) is not."""
    if not _is_number(value):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


class Section:
    """One mapping of a config file, read key by key.

    ``prefix`` is the dotted path of the mapping (``"controller"``); ``source`` names the file.
    """

    def __init__(self, source: str, prefix: str, data: Any) -> None:
        self.source = source
        self.prefix = prefix
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(source, prefix or "(top level)",
                              f"must be a mapping, not {_kind(data)}")
        for key in data:
            if not isinstance(key, str):
                raise ConfigError(source, self.key(str(key)), "keys must be strings")
        self.data: Mapping[str, Any] = data
        self._used: set[str] = set()

    def key(self, name: str) -> str:
        """The dotted name of ``name`` in this section."""
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, reason: str) -> ConfigError:
        return ConfigError(self.source, self.key(name), reason)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        """The value as written (marked as read), or ``default``."""
        self._used.add(name)
        return self.data.get(name, default)

    def number(
        self,
        name: str,
        default: float,
        *,
        minval: float | None = None,
        maxval: float | None = None,
        above: float | None = None,
        below: float | None = None,
    ) -> float:
        """A finite real number within the given bounds (``above``/``below`` are strict)."""
        value = self.raw(name, default)
        if not _is_finite_number(value):
            raise self.error(name, f"must be a finite number, not {_show(value)}")
        value = float(value)
        if minval is not None and value < minval:
            raise self.error(name, f"must be >= {minval:g}, not {value:g}")
        if maxval is not None and value > maxval:
            raise self.error(name, f"must be <= {maxval:g}, not {value:g}")
        if above is not None and value <= above:
            raise self.error(name, f"must be > {above:g}, not {value:g}")
        if below is not None and value >= below:
            raise self.error(name, f"must be < {below:g}, not {value:g}")
        return value

    def optional_number(self, name: str, **bounds: float) -> float | None:
        if self.data.get(name) is None:
            self._used.add(name)
            return None
        return self.number(name, 0.0, **bounds)

    def integer(
        self, name: str, default: int, *, minval: int | None = None, maxval: int | None = None
    ) -> int:
        value = self.raw(name, default)
        if not isinstance(value, int) or isinstance(value, bool):
            raise self.error(name, f"must be an integer, not {_show(value)}")
        if minval is not None and value < minval:
            raise self.error(name, f"must be an integer >= {minval}, not {value}")
        if maxval is not None and value > maxval:
            raise self.error(name, f"must be an integer <= {maxval}, not {value}")
        return value

    def optional_integer(self, name: str, **bounds: int) -> int | None:
        if self.data.get(name) is None:
            self._used.add(name)
            return None
        return self.integer(name, 0, **bounds)

    def boolean(self, name: str, default: bool) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, not {_show(value)}")
        return value

    def string(self, name: str, default: str) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, not {_show(value)}")
        return value

    def optional_string(self, name: str) -> str | None:
        if self.data.get(name) is None:
            self._used.add(name)
            return None
        return self.string(name, "")

    def choice(self, name: str, default: str, choices: Sequence[str]) -> str:
        value = self.string(name, default)
        if value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)}, not {_show(value)}")
        return value

    def sign(self, name: str, default: int = 1) -> int:
        value = self.raw(name, default)
        if value not in (1, -1) or isinstance(value, bool):
            raise self.error(name, f"must be 1 or -1, not {_show(value)}")
        return int(value)

    def numbers(self, name: str, default: Sequence[float], *, lengths: Sequence[int],
                minval: float | None = None, maxval: float | None = None) -> tuple[float, ...]:
        """A list of finite numbers whose length is one of ``lengths``, each within bounds."""
        value = self.raw(name, list(default))
        if (not isinstance(value, (list, tuple)) or len(value) not in lengths
                or not all(_is_finite_number(v) for v in value)):
            want = " or ".join(str(n) for n in lengths)
            raise self.error(name, f"must be a list of {want} numbers, not {_show(value)}")
        if minval is not None and any(v < minval for v in value):
            raise self.error(name, f"entries must be >= {minval:g}, not {_show(value)}")
        if maxval is not None and any(v > maxval for v in value):
            raise self.error(name, f"entries must be <= {maxval:g}, not {_show(value)}")
        return tuple(float(v) for v in value)

    def section(self, name: str) -> Section:
        """The nested mapping ``name`` (empty when absent)."""
        return Section(self.source, self.key(name), self.raw(name))

    def finish(self) -> None:
        """Refuse every key that no reader asked for."""
        unknown = [k for k in self.data if k not in self._used]
        if unknown:
            raise self.error(unknown[0], "unknown key")


def _kind(value: Any) -> str:
    return "null" if value is None else type(value).__name__


_SHOW = reprlib.Repr()
_SHOW.maxlevel, _SHOW.maxlist, _SHOW.maxtuple, _SHOW.maxdict = 2, 4, 4, 3
_SHOW.maxstring, _SHOW.maxother, _SHOW.maxlong = 36, 36, 36


def _show(value: Any) -> str:
    """A value for a message, at most 40 characters: cut while it is formatted (a bounded
    ``reprlib``), so a huge list or a long string is never formatted whole."""
    text = _SHOW.repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
