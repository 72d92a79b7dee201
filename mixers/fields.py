"""Typed reading of YAML mappings with errors that name the key and the value.

Frames, scenarios and the service configuration are all read through
:class:`Section`, so every file in the product rejects unknown keys and bad
values in the same words::

    >>> s = Section({"rate_hz": 10, "colour": "red"}, "scenario")
    >>> s.number("rate_hz", positive=True)
    10.0
    >>> s.finish()
    Traceback (most recent call last):
    ...
    mixers.errors.ConfigError: scenario: unknown key 'colour' (expected one of: rate_hz)
"""

from __future__ import annotations

import argparse
import difflib
import math
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar, overload

import numpy as np
import yaml

from .errors import ConfigError

_MISSING: Any = object()

#: The type of a getter's ``default``: a getter returns its checked type or, when the key is
#: absent, the default as given (``None`` for optional keys).
D = TypeVar("D")


class _Loader(yaml.SafeLoader):
    """Safe loader that reads ``8.3585e5`` as a float (YAML 1.2), not as a string.

    PyYAML follows YAML 1.1, whose float pattern needs a dot and a signed
    exponent; the scenario format documents exactly such numbers.
    """


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str) -> Any:
    """``yaml.safe_load`` with YAML 1.2 floats."""
    return yaml.load(text, Loader=_Loader)


def load_yaml_mapping(path: str | Path, what: str) -> dict[str, Any]:
    """Read a YAML file whose top level must be a mapping.

    Raises
    ------
    ConfigError
        The file is missing, is not UTF-8, is not valid YAML, or its top level is not a mapping.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{what} file '{path}': cannot be read ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} file '{path}': not UTF-8 text (byte 0x{exc.object[exc.start]:02x} "
                          f"at offset {exc.start})") from None
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what} file '{path}': not valid YAML ({exc})") from exc
    if not isinstance(data, Mapping):
        raise ConfigError(f"{what} file '{path}': expected a mapping at the top level, found {type(data).__name__}")
    return dict(data)


class Section:
    """One mapping of a configuration file, read key by key.

    Parameters
    ----------
    mapping : Mapping
        The parsed YAML mapping.
    where : str
        Dotted location used in error messages (``"scenario.adaptation"``).
    """

    def __init__(self, mapping: Any, where: str) -> None:
        if not isinstance(mapping, Mapping):
            raise ConfigError(f"{where}: expected a mapping, found {type(mapping).__name__} {mapping!r}")
        self._mapping = mapping
        self._where = where
        self._known: list[str] = []

    def _name(self, key: str) -> str:
        return f"{self._where}.{key}"

    def keys(self) -> list[str]:
        """The keys as given (for sections whose keys are names, like a law's parameters)."""
        return [str(key) for key in self._mapping]

    def has(self, key: str) -> bool:
        self._known.append(key)
        return key in self._mapping

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        """The value of ``key`` as parsed, or ``default``; missing and no default is an error."""
        self._known.append(key)
        if key in self._mapping:
            return self._mapping[key]
        if default is _MISSING:
            # Only a key no reader has claimed can be the misspelt one ('reference_model' is no typo of
            # 'reference'); a valid key read later cannot be told apart here, hence a cutoff that keeps
            # one-letter slips and truncations ('effect', 0.63) but not mere likeness ('effectiveness', 0.55).
            unclaimed = [str(k) for k in self._mapping if k not in self._known]
            near = difflib.get_close_matches(key, unclaimed, n=1, cutoff=0.6)
            hint = f" (found unknown key '{near[0]}': a typo?)" if near else ""
            raise ConfigError(f"{self._name(key)}: missing (required){hint}")
        return default

    @overload
    def number(self, key: str, *, positive: bool = ..., minimum: float | None = ..., maximum: float | None = ...,
               integer: Literal[False] = ...) -> float: ...
    @overload
    def number(self, key: str, *, positive: bool = ..., minimum: float | None = ..., maximum: float | None = ...,
               integer: Literal[True]) -> int: ...
    @overload
    def number(self, key: str, default: D, *, positive: bool = ..., minimum: float | None = ...,
               maximum: float | None = ..., integer: Literal[False] = ...) -> float | D: ...
    @overload
    def number(self, key: str, default: D, *, positive: bool = ..., minimum: float | None = ...,
               maximum: float | None = ..., integer: Literal[True]) -> int | D: ...

    def number(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        positive: bool = False,
        minimum: float | None = None,
        maximum: float | None = None,
        integer: bool = False,
    ) -> Any:
        """A finite real number: ``int`` with ``integer=True``, else ``float`` (or ``default`` when absent)."""
        value = self.raw(key, default)
        if value is default and default is not _MISSING:
            return default
        return check_number(
            value, self._name(key), positive=positive, minimum=minimum, maximum=maximum, integer=integer
        )

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise ConfigError(f"{self._name(key)}: expected true or false, found {value!r}")
        return value

    @overload
    def string(self, key: str, *, choices: Sequence[str] | None = ...) -> str: ...
    @overload
    def string(self, key: str, default: D, *, choices: Sequence[str] | None = ...) -> str | D: ...

    def string(self, key: str, default: Any = _MISSING, *, choices: Sequence[str] | None = None) -> Any:
        value = self.raw(key, default)
        if value is default and default is not _MISSING:
            return default
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{self._name(key)}: expected a non-empty string, found {value!r}")
        if choices is not None and value not in choices:
            raise ConfigError(f"{self._name(key)}: '{value}' is not one of {', '.join(choices)}")
        return value

    @overload
    def vector(self, key: str, *, length: int | None = ...) -> np.ndarray: ...
    @overload
    def vector(self, key: str, default: D, *, length: int | None = ...) -> np.ndarray | D: ...

    def vector(self, key: str, default: Any = _MISSING, *, length: int | None = None) -> Any:
        """A 1-D float array of finite numbers, optionally of a given length."""
        value = self.raw(key, default)
        if value is default and default is not _MISSING:
            return default
        return check_vector(value, self._name(key), length=length)

    @overload
    def matrix(self, key: str, *, shape: tuple[int, int] | None = ...) -> np.ndarray: ...
    @overload
    def matrix(self, key: str, default: D, *, shape: tuple[int, int] | None = ...) -> np.ndarray | D: ...

    def matrix(self, key: str, default: Any = _MISSING, *, shape: tuple[int, int] | None = None) -> Any:
        """A 2-D float array (list of rows) of finite numbers."""
        value = self.raw(key, default)
        if value is default and default is not _MISSING:
            return default
        return check_matrix(value, self._name(key), shape=shape)

    def section(self, key: str, default: Any = _MISSING) -> Section:
        value = self.raw(key, default)
        return Section(value, self._name(key))

    def sequence(self, key: str, default: Any = _MISSING) -> list[Any]:
        value = self.raw(key, default)
        if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
            raise ConfigError(f"{self._name(key)}: expected a list, found {value!r}")
        return list(value)

    def finish(self) -> None:
        """Raise on any key that was never read: unknown keys are errors, not ignored."""
        unknown = [k for k in self._mapping if k not in self._known]
        if unknown:
            expected = ", ".join(sorted(set(self._known)))
            raise ConfigError(f"{self._where}: unknown key '{unknown[0]}' (expected one of: {expected})")


@overload
def check_number(value: Any, name: str, *, positive: bool = ..., minimum: float | None = ...,
                 maximum: float | None = ..., integer: Literal[False] = ...) -> float: ...
@overload
def check_number(value: Any, name: str, *, positive: bool = ..., minimum: float | None = ...,
                 maximum: float | None = ..., integer: Literal[True]) -> int: ...
@overload
def check_number(value: Any, name: str, *, positive: bool = ..., minimum: float | None = ...,
                 maximum: float | None = ..., integer: bool) -> float | int: ...


def check_number(
    value: Any,
    name: str,
    *,
    positive: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
    integer: bool = False,
) -> Any:
    """Validate one scalar; returns ``float`` (or ``int`` with ``integer=True``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name}: expected a number, found {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{name}: expected a finite number, found {value!r}")
    if integer:
        if float(value) != int(value):
            raise ConfigError(f"{name}: expected a whole number, found {value!r}")
        value = int(value)
    else:
        value = float(value)
    if positive and value <= 0:
        raise ConfigError(f"{name}: must be > 0, found {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{name}: must be >= {minimum}, found {value!r}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{name}: must be <= {maximum}, found {value!r}")
    return value


def check_vector(value: Any, name: str, *, length: int | None = None) -> np.ndarray:
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
        if isinstance(value, np.ndarray) and value.ndim == 1:
            value = value.tolist()
        else:
            raise ConfigError(f"{name}: expected a list of numbers, found {value!r}")
    items = [check_number(v, f"{name}[{i}]") for i, v in enumerate(value)]
    if length is not None and len(items) != length:
        raise ConfigError(f"{name}: expected {length} entries, found {len(items)}")
    return np.array(items, dtype=float)


def check_matrix(value: Any, name: str, *, shape: tuple[int, int] | None = None) -> np.ndarray:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)) or not value:
        raise ConfigError(f"{name}: expected a matrix as a list of rows, found {value!r}")
    rows = [check_vector(row, f"{name}[{i}]") for i, row in enumerate(value)]
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise ConfigError(f"{name}: rows have different lengths {[len(r) for r in rows]}")
    matrix = np.array(rows, dtype=float)
    if shape is not None and matrix.shape != shape:
        raise ConfigError(f"{name}: expected shape {shape[0]} x {shape[1]}, "
                          f"found {matrix.shape[0]} x {matrix.shape[1]}")
    return matrix


def number_option(*, low: float = -math.inf, high: float = math.inf, low_open: bool = False,
                  integer: bool = False) -> Callable[[str], Any]:
    """An ``argparse`` ``type=``: a finite number in ``[low, high]`` (``(low, high]`` with
    ``low_open``), ``int`` with ``integer=True``; errors name the value as given.

    >>> number_option(low=0, low_open=True)("2.5")
    2.5
    >>> number_option(low=0, low_open=True, integer=True)("-3")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: expected a whole number > 0, found '-3'
    """
    what = "whole number" if integer else "number"
    if high == math.inf:
        expected = f"expected a {what} {'>' if low_open else '>='} {low:g}"
    else:
        expected = f"expected a {what} in {'(' if low_open else '['}{low:g}, {high:g}]"

    def parse(text: str) -> Any:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{expected}, found {text!r}") from None
        too_low = value <= low if low_open else value < low
        if not math.isfinite(value) or too_low or value > high:
            raise argparse.ArgumentTypeError(f"{expected}, found {text!r}")
        return value

    return parse
