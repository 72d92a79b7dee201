"""The bridge script calls only bindings that ArduPilot's docs.lua declares, with matching arity;
the emulated bindings declare the same signatures."""

import re
from pathlib import Path

import pytest

from companion.bridge.ardupilot.install import script_template
from sitl_stub.ardupilot.scripting import SIGNATURES

DOCS = Path(__file__).resolve().parents[1] / "data" / "ardupilot" / "docs_lua_subset.lua"

# What the script may call besides bindings: Lua 5.3's base library and the modules it uses.
LUA_BASE = {"assert", "error", "pcall", "tostring", "type", "ipairs", "pairs", "select"}
LUA_MODULES = {"string", "math", "table"}
# Receivers that hold userdata returned by bindings, by the type docs.lua gives them.
RECEIVER_TYPES = {"tbl": "motor_factor_table_ud", "gyro": "Vector3f_ud", "accel": "Vector3f_ud"}


def docs_signatures(text: str) -> dict[str, set[tuple[int, int | None]]]:
    """``name -> {(required, total)}`` from ``---@param`` blocks before each ``function`` line."""
    signatures: dict[str, set[tuple[int, int | None]]] = {}
    params: list[str] = []
    for raw in text.splitlines():
        line = raw.strip()
        param = re.match(r"---@param\s+(\S+)", line)
        if param:
            params.append(param.group(1))
            continue
        function = re.match(r"function\s+([\w.:]+)\((.*)\)\s*end", line)
        if function:
            names = [p.strip() for p in function.group(2).split(",") if p.strip()]
            variadic = "..." in names
            declared = [n for n in names if n != "..."]
            optional = {p.rstrip("?") for p in params if p.endswith("?")}
            required = 0
            for n in declared:
                if n in optional:
                    break
                required += 1
            if variadic:
                # a variadic after optional units/multipliers: the data values may be any number
                required = min(required, len(declared))
            total = None if variadic else len(declared)
            signatures.setdefault(function.group(1), set()).add((required, total))
            params = []
        elif not line.startswith("---"):
            params = []
    return signatures


def split_arguments(text: str) -> int:
    """Number of top-level comma-separated arguments in ``text``."""
    if not text.strip():
        return 0
    depth, count = 0, 1
    quote = None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            count += 1
    return count


def strip_strings_and_comments(source: str) -> str:
    """``source`` with every string literal emptied and every ``--`` comment removed (lines kept)."""
    out: list[str] = []
    i, n = 0, len(source)
    while i < n:
        ch = source[i]
        if ch in "\"'":
            end = i + 1
            while source[end] != ch:
                end += 2 if source[end] == "\\" else 1
            out.append(ch + ch)
            i = end + 1
        elif source.startswith("--", i):
            while i < n and source[i] != "\n":
                i += 1
        else:
            out.append(ch)
            i += 1
    return "".join(out)


def calls(source: str) -> list[tuple[str, str | None, str, int, int]]:
    """(receiver, separator, name, argument count, line) of every call in ``source``."""
    code = strip_strings_and_comments(source)
    found = []
    for match in re.finditer(r"(?:(\w+)\s*(\([^()]*\))?\s*([.:]))?\b(\w+)\s*\(", code):
        receiver, called, separator, name = match.groups()
        line = code.count("\n", 0, match.start()) + 1
        if called is not None:  # f(...):method(...): f's own call
            found.append((None, None, receiver, split_arguments(called[1:-1]), line))
        start = match.end()
        depth, end = 1, start
        while depth:
            depth += {"(": 1, ")": -1}.get(code[end], 0)
            end += 1
        found.append((receiver, separator, name, split_arguments(code[start:end - 1]), line))
    return found


def matches(signatures: set[tuple[int, int | None]], count: int) -> bool:
    return any(required <= count and (total is None or count <= total) for required, total in signatures)


@pytest.fixture(scope="module")
def documented():
    return docs_signatures(DOCS.read_text(encoding="utf-8"))


def test_docs_parser_reads_known_signatures(documented):
    assert documented["mavlink:init"] == {(2, 2)}
    assert documented["logger:write"] == {(3, None)}
    assert documented["motor_factor_table_ud:roll"] == {(1, 1), (2, 2)}
    assert documented["millis"] == {(0, 0)}


def test_every_emulated_binding_has_the_documented_arity(documented):
    for name, (required, total) in SIGNATURES.items():
        assert name in documented, f"{name} is emulated but not in docs.lua"
        allowed = documented[name]
        lowest = min(r for r, _ in allowed)
        highest = None if any(t is None for _, t in allowed) else max(t for _, t in allowed if t is not None)
        if name == "logger:write":
            # docs: name, labels, format, units?, multipliers?, data1, ...: at least one value follows
            assert (lowest, highest) == (3, None) and (required, total) == (4, None)
        else:
            assert (required, total) == (lowest, highest), name


def test_every_call_in_the_script_is_a_documented_binding_with_matching_arity(documented):
    source = script_template()
    local_functions = set(re.findall(r"local function (\w+)", source))
    checked = 0
    for receiver, separator, name, count, line in calls(source):
        if receiver is None or separator is None:
            if name in local_functions or name in LUA_BASE or name in {"function", "if", "elseif", "while", "and",
                                                                         "or", "not", "return", "until"}:
                continue
            key = name
        elif receiver in LUA_MODULES:
            continue
        elif separator == ".":
            key = f"{receiver}:{name}"  # pcall(Motors_dynamic.load_factors, Motors_dynamic, ...) form
            assert key in documented, f"line {line}: {receiver}.{name} is not a documented binding"
            checked += 1
            continue
        else:
            key = f"{RECEIVER_TYPES.get(receiver, receiver)}:{name}"
            if receiver not in RECEIVER_TYPES and receiver not in {"mavlink", "Motors_dynamic", "motors", "ahrs",
                                                                    "gcs", "logger"}:
                # the result of a call, e.g. millis():toint()
                key = f"uint32_t_ud:{name}"
        assert key in documented, f"line {line}: {key} is not in docs.lua"
        assert matches(documented[key], count), f"line {line}: {key} called with {count} arguments, docs.lua: " \
                                                f"{documented[key]}"
        checked += 1
    assert checked >= 30  # the parser found the script's binding calls


def test_call_parser_sees_arguments_and_receivers():
    found = calls('local x = millis():toint()\ntbl:roll(m, f[i])\nlogger:write("A", "a,b", "ff", x, g(1, 2))\n')
    assert ("tbl", ":", "roll", 2, 2) in found
    assert (None, None, "millis", 0, 1) in found
    assert ("millis", ":", "toint", 0, 1) in found
    assert ("logger", ":", "write", 5, 3) in found
