"""Scenario overrides from the command line: ``--set KEY=VALUE`` with a dotted KEY.

KEY is a path into the scenario dict (the tables of a scenario TOML file): ``t_max=5``,
``observer.c=800``, ``plant.contact_check=strict``, ``controller.departures.swing_speed_cap=inf``,
``disturbances.1.k1=40`` (a list item by its 0-based index). VALUE is read as a TOML value when
it parses (numbers, ``true``/``false``, quoted strings, arrays ``[0.69, 0.72]``, inline tables,
``inf``/``nan``; also JSON's ``Infinity``/``-Infinity``/``NaN``), else taken as plain text.
Missing tables on the way are created. Nothing here knows the scenario's field names: the
resolved scenario (:func:`biped_codegen.scenarios.get_scenario`) checks them.

Also :func:`to_toml`, which writes a scenario dict back as a TOML file that
``biped simulate --config`` reads.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from collections.abc import Iterable, Mapping
from typing import Any

_JSON_SPECIAL = {"Infinity": math.inf, "+Infinity": math.inf, "-Infinity": -math.inf,
                 "NaN": math.nan}
_SEGMENT = re.compile(r"^[A-Za-z0-9_-]+$")


def parse_value(text: str) -> Any:
    """A ``--set`` VALUE: a TOML value when it parses, else the text itself."""
    stripped = text.strip()
    if stripped in _JSON_SPECIAL:
        return _JSON_SPECIAL[stripped]
    try:
        return tomllib.loads(f"v = {stripped}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_assignment(item: str) -> tuple[str, Any]:
    """``KEY=VALUE`` -> (dotted key, value); ValueError naming ``item`` on bad syntax."""
    key, sep, value = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"--set {item!r}: expected KEY=VALUE (e.g. t_max=5, observer.c=800)")
    parts = key.split(".")
    if any(not _SEGMENT.match(p) for p in parts):
        raise ValueError(f"--set {item!r}: KEY must be dotted names such as "
                         f"controller.solver.method (letters, digits, _ and -)")
    if not value.strip():
        raise ValueError(f"--set {item!r}: empty VALUE")
    return key, parse_value(value)


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """Several ``KEY=VALUE`` items -> {dotted key: value}, in order (a later one wins)."""
    out: dict[str, Any] = {}
    for item in items:
        key, value = parse_assignment(item)
        out[key] = value
    return out


def apply_overrides(scenario: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A deep copy of ``scenario`` with each dotted key set; tables created as needed.

    A list is entered by a 0-based index (``disturbances.0.mass_scale``). Raises ValueError
    naming the key when the path crosses a value that is not a table or a list, or an index is
    out of range."""
    out = copy.deepcopy(dict(scenario))
    for key, value in overrides.items():
        parts = key.split(".")
        node: Any = out
        for depth, part in enumerate(parts):
            last = depth == len(parts) - 1
            where = ".".join(parts[:depth + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ValueError(f"{key}: {'.'.join(parts[:depth]) or 'scenario'} is a "
                                     f"list of {len(node)}; {part!r} is not an index in it")
                idx: Any = int(part)
            elif isinstance(node, dict):
                idx = part
            else:
                raise ValueError(f"{key}: {'.'.join(parts[:depth])} is "
                                 f"{type(node).__name__} {node!r}, not a table")
            if last:
                node[idx] = copy.deepcopy(value)
            else:
                if isinstance(node, dict) and part not in node:
                    node[part] = {}
                elif isinstance(node, dict) and node[part] is None:
                    raise ValueError(f"{key}: {where} is None, not a table")
                node = node[idx]
    return out


def for_json(value: Any) -> Any:
    """A value for strict JSON: a non-finite float as the text ``--set`` reads back
    ("Infinity", "-Infinity", "NaN"), tuples as lists; the rest unchanged."""
    if isinstance(value, float) and not math.isfinite(value):
        return json.dumps(value)
    if isinstance(value, dict):
        return {k: for_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [for_json(v) for v in value]
    return value


# -- writing TOML ----------------------------------------------------------------------------
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _scalar(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_scalar(x, f"{where}[{i}]") for i, x in enumerate(v)) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_scalar(x, f'{where}.{k}')}"
                               for k, x in v.items()) + "}"
    if v is None:
        raise ValueError(f"{where}: None has no TOML form")
    if hasattr(v, "item"):  # a numpy scalar
        return _scalar(v.item(), where)
    raise ValueError(f"{where}: {type(v).__name__} has no TOML form")


def _table_list(v: Any) -> bool:
    return isinstance(v, list | tuple) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _emit(data: Mapping[str, Any], prefix: str, lines: list[str]) -> None:
    plain = [(k, v) for k, v in data.items() if not isinstance(v, Mapping) and not _table_list(v)]
    for k, v in plain:
        lines.append(f"{_key(k)} = {_scalar(v, prefix + k)}")
    for k, v in data.items():
        if isinstance(v, Mapping):
            lines += ["", f"[{prefix}{_key(k)}]"]
            _emit(v, f"{prefix}{_key(k)}.", lines)
        elif _table_list(v):
            for item in v:
                lines += ["", f"[[{prefix}{_key(k)}]]"]
                _emit(item, f"{prefix}{_key(k)}.", lines)


def to_toml(data: Mapping[str, Any]) -> str:
    """``data`` (a scenario dict) as TOML text: tables for dicts, ``[[x]]`` for lists of
    dicts. Raises ValueError naming the key of a value TOML cannot hold (None)."""
    lines: list[str] = []
    _emit(data, "", lines)
    return "\n".join(lines).lstrip("\n") + "\n"
