"""Reading scenarios: files (TOML) into the frozen :class:`~consensus_mj.spec.schema.Scenario`, and changed copies.

Files are read as regular files only, at most 16 MiB, UTF-8, parsed with
``tomllib`` and validated by the model. A changed copy
(:func:`with_values`: ``--seed``, ``--duration``, ``--plant``, sweep points,
the Python API's keywords) is the file's parsed data with key paths set,
validated again by the same model: no text is rewritten.

Every problem is one :class:`ScenarioError` line naming the file (or the
flag or keyword the user typed), the key path (arrays indexed from 0) and
what was expected, e.g.
``paper.toml: topology.graphs[2].edges[3]: agent 7 does not exist (agents are 1..4)``.
"""

from __future__ import annotations

import copy
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from pydantic_core import PydanticCustomError

from ..core.errors import BadInput
from ..resources import bundled_scenario, bundled_scenario_names
from .schema import (
    KEY_PATTERN,
    MAX_ARRAY_DEPTH,
    MAX_DEPTH,
    MAX_FILE_BYTES,
    Scenario,
    describe,
    fmt,
    one_line,
    scenario_json_schema,
)

__all__ = [
    "ScenarioError",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "with_values",
    "assign",
    "key_parts",
    "translate",
    "scenario_json_schema",
]


class ScenarioError(BadInput):
    """An invalid scenario or override: the message is one line, file (or flag) and key first.

    Attributes
    ----------
    where : str
        The file or flag the problem is in (``paper.toml``, ``--duration``).
    key : str
        The key path (``controller.gamma``), "" for the file as a whole.
    """

    def __init__(self, message: str, *, where: str = "", key: str = "") -> None:
        super().__init__(one_line(message))
        self.where, self.key = where, key


def _problem(where: str, key: str, message: str) -> ScenarioError:
    return ScenarioError(f"{where}: {key or '(top level)'}: {message}", where=where, key=key)


# --------------------------------------------------------------- messages ---


def _got(value: Any) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return str(value)
    return describe(value)


def _key_path(loc: tuple) -> str:
    parts = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif isinstance(item, str) and item.startswith("<"):
            continue  # a union tag, not a key
        else:
            parts.append(f".{item}")
    return "".join(parts)


_BOUNDS = {"greater_than": (">", "gt"), "greater_than_equal": (">=", "ge"), "less_than": ("<", "lt"),
           "less_than_equal": ("<=", "le")}
_PLAIN = {
    "float_type": "expected a number, got {found}",
    "int_type": "expected an integer, got {found}",
    "int_from_float": "expected an integer, got {found}",
    "bool_type": "expected true or false, got {found}",
    "string_type": "expected a string, got {found}",
    "list_type": "expected an array, got {found}",
    "tuple_type": "expected an array, got {found}",
    "model_type": "expected a table, got {found}",
    "dict_type": "expected a table, got {found}",
    "model_attributes_type": "expected a table, got {found}",
}


def _message(kind: str, ctx: dict, value: Any) -> str:
    if kind in _BOUNDS:
        op, limit = _BOUNDS[kind]
        bound = ctx.get(limit)
        number = "an integer" if isinstance(bound, int) and not isinstance(bound, bool) else "a number"
        return f"expected {number} {op} {fmt(bound)}, got {_got(value)}"
    if kind in _PLAIN:
        return _PLAIN[kind].format(found=describe(value))
    return {
        "finite_number": lambda: f"expected a finite number, got {value}",
        "too_long": lambda: f"expected at most {ctx.get('max_length')} entries, got {ctx.get('actual_length')}",
        "too_short": lambda: f"expected at least {ctx.get('min_length')} entries, got {ctx.get('actual_length')}",
        "string_too_long": lambda: f"expected at most {ctx.get('max_length')} characters, got "
                                   f"{len(value) if isinstance(value, str) else '?'}",
        "string_too_short": lambda: f"expected at least {ctx.get('min_length')} characters, got {describe(value)}",
        "string_pattern_mismatch": lambda: f"expected a name matching {ctx.get('pattern')}, got {describe(value)}",
        "literal_error": lambda: f"expected one of {ctx.get('expected')}, got {describe(value)}",
        "enum": lambda: f"expected one of {ctx.get('expected')}, got {describe(value)}",
        "missing": lambda: "missing",
        "extra_forbidden": lambda: "unknown key",
    }.get(kind, lambda: f"invalid value, got {describe(value)}")()


def translate(error: ValidationError) -> tuple[str, str]:
    """The first error of ``error`` as ``(key path, message)``."""
    first = error.errors(include_url=False)[0]
    kind, ctx, value = first["type"], first.get("ctx") or {}, first.get("input")
    path = _key_path(tuple(first["loc"]))
    if kind == "scenario":
        path += str(ctx.get("sub", ""))
        message = str(ctx.get("message", ""))
    else:
        message = _message(kind, ctx, value)
    return path.lstrip("."), message


# ---------------------------------------------------------------- reading ---


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario file, or a bundled scenario by name.

    Parameters
    ----------
    path_or_name : str or Path
        A path to a ``.toml`` file, or the stem of a file in ``scenarios/``.

    Raises
    ------
    ScenarioError
        A missing, unreadable, non-regular (directory, FIFO, device) or
        oversized (> 16 MiB) file, non-UTF-8 text, invalid TOML or any
        invalid key (one line).
    """
    if not isinstance(path_or_name, (str, os.PathLike)) or isinstance(path_or_name, bytes):
        raise ScenarioError(f"load_scenario: expected a path or a bundled scenario's name, got "
                            f"{type(path_or_name).__name__}", where="load_scenario")
    path = Path(path_or_name)
    if not os.path.lexists(path) and path.suffix == "" and len(path.parts) == 1:
        bundled = bundled_scenario(str(path_or_name))
        if bundled is None:
            names = bundled_scenario_names()
            raise ScenarioError(f"{path_or_name}: no such file and no bundled scenario of that name "
                                f"(bundled: {', '.join(names)}; consensus-mj list)", where=str(path_or_name))
        path = bundled
    source = one_line(path.name or str(path))  # "." has no name: the path itself names it
    data = read_capped(path, source)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ScenarioError(f"{source}: cannot read file (not UTF-8 text: byte {error.start} is invalid)", where=source) from None
    return parse_scenario(text, source=source, default_name=path.stem, base_dir=path.parent, source_bytes=data)


def _kind_of(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_capped(path: Path, source: str, *, limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; never blocks on a FIFO.

    Raises
    ------
    ScenarioError
        ``{source}: cannot read file (...)``.
    """

    def refuse(reason: str) -> ScenarioError:
        return ScenarioError(f"{source}: cannot read file ({reason})", where=source)

    try:
        info = os.stat(path)
    except (OSError, ValueError) as error:
        raise refuse(getattr(error, "strerror", None) or str(error)) from None
    if not stat.S_ISREG(info.st_mode):
        raise refuse(f"{_kind_of(info.st_mode)}, expected a regular file")
    if info.st_size > limit:
        raise refuse(f"{info.st_size} bytes, more than {limit // 2**20} MiB")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except (OSError, ValueError) as error:
        raise refuse(getattr(error, "strerror", None) or str(error)) from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):  # replaced between stat and open
            raise refuse(f"{_kind_of(mode)}, expected a regular file")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise refuse(f"more than {limit // 2**20} MiB")
    except OSError as error:
        raise refuse(error.strerror or str(error)) from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def parse_scenario(
    text: str,
    *,
    source: str = "<string>",
    default_name: str = "scenario",
    base_dir: Path | None = None,
    source_bytes: bytes | None = None,
) -> Scenario:
    """Parse and validate scenario TOML text; see :func:`load_scenario`.

    Parameters
    ----------
    text : str
        The TOML text.
    source : str
        File name used in error messages.
    default_name : str
        ``name`` when the file has none (made safe: other characters become ``_``).
    base_dir : Path, optional
        Resolves relative paths in the file (``plant.robot``).
    source_bytes : bytes, optional
        The file's exact bytes (default: ``text`` encoded as UTF-8).

    Raises
    ------
    ScenarioError
        Invalid TOML or any invalid key (one line).
    """
    source = one_line(source)
    if not isinstance(text, str):
        raise ScenarioError(f"{source}: cannot read file (expected text, got {type(text).__name__})", where=source)
    if len(text) > MAX_FILE_BYTES:
        raise ScenarioError(f"{source}: cannot read file (more than {MAX_FILE_BYTES // 2**20} MiB)", where=source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{source}: invalid TOML ({' '.join(str(error).split())})", where=source) from None
    except RecursionError:
        raise ScenarioError(f"{source}: invalid TOML (nested too deeply)", where=source) from None
    check_depth(data, source)
    if source_bytes is None:
        source_bytes = text.encode("utf-8", "surrogatepass")
    return build(data, source=source, default_name=default_name, base_dir=base_dir, source_bytes=source_bytes)


def check_depth(data: Any, where: str) -> None:
    """Refuse tables and arrays nested deeper than the format uses (no recursion)."""
    stack: list[tuple[Any, str, int, int]] = [(data, "", 1, 0)]
    while stack:
        node, path, depth, arrays = stack.pop()
        if depth > MAX_DEPTH or arrays > MAX_ARRAY_DEPTH:
            raise _problem(where, path.lstrip("."), f"expected tables and arrays nested at most {MAX_DEPTH} deep "
                                                    f"(arrays at most {MAX_ARRAY_DEPTH}), got deeper nesting")
        if isinstance(node, dict):
            stack.extend((v, f"{path}.{k}", depth + 1, 0) for k, v in node.items() if isinstance(v, (dict, list)))
        elif isinstance(node, list):
            stack.extend((v, f"{path}[{i}]", depth + 1, arrays + 1 if isinstance(v, list) else 0)
                         for i, v in enumerate(node) if isinstance(v, (dict, list)))


def build(data: dict, *, source: str, default_name: str, base_dir: Path | None, source_bytes: bytes,
          labels: dict[str, str] | None = None) -> Scenario:
    """Validate file-format ``data`` into a :class:`Scenario` (errors about a labelled key name its label)."""
    try:
        scenario = Scenario.model_validate(data, context={"base_dir": base_dir, "default_name": default_name})
    except ValidationError as error:
        key, message = translate(error)
        raise _labelled(source, key, message, labels or {}) from None
    except PydanticCustomError as error:  # raised outside a validator's reach
        raise ScenarioError(f"{source}: {error.context.get('message', str(error)) if error.context else error}",
                            where=source) from None
    except RecursionError:
        raise ScenarioError(f"{source}: expected nesting the format allows, got deeper nesting", where=source) from None
    scenario._source = source
    scenario._source_bytes = source_bytes
    scenario._data = data
    scenario._base_dir = base_dir
    return scenario


def _labelled(source: str, key: str, message: str, labels: dict[str, str]) -> ScenarioError:
    """An error at ``key``: under the label of the changed key it is about, else under the file's name."""
    for changed, label in labels.items():
        if key == changed or key.startswith(changed + ".") or key.startswith(changed + "["):
            below = key[len(changed):].lstrip(".")
            return ScenarioError(f"{label}: {below + ': ' if below else ''}{message}", where=label, key=key)
    if labels:  # a changed value made another key invalid: say which change
        return ScenarioError(f"{', '.join(labels.values())}: {source}: {key or '(top level)'}: {message}",
                             where=next(iter(labels.values())), key=key)
    return _problem(source, key, message)


# ----------------------------------------------------------- changed copies ---


def key_parts(key: str) -> list[str | int]:
    """``"topology.graphs[0].pinned"`` -> ``["topology", "graphs", 0, "pinned"]``."""
    return [int(p[1:-1]) if p.startswith("[") else p for p in re.findall(r"[A-Za-z_][A-Za-z0-9_]*|\[\d+\]", key)]


def assign(data: dict, key: str, value: Any, *, label: str) -> None:
    """Set ``key`` (a key path) in file data; tables on the way are created.

    Raises
    ------
    ScenarioError
        ``{label}: ...`` when the path does not fit the data (an index past
        an array's end, a key inside a value).
    """
    if not re.fullmatch(KEY_PATTERN, key):
        raise ScenarioError(f"{label}: expected a key path such as controller.gamma, got {key!r}", where=label)
    parts = key_parts(key)
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise ScenarioError(f"{label}: no entry [{part}] in the scenario file", where=label)
        elif not isinstance(node, dict):
            raise ScenarioError(f"{label}: {part} is not inside a table", where=label)
        if last:
            node[part] = value
        else:
            if isinstance(part, str) and part not in node:
                node[part] = [] if isinstance(parts[i + 1], int) else {}
            node = node[part]


def with_values(scenario: Scenario, values: dict[str, Any], *, labels: dict[str, str]) -> Scenario:
    """``scenario`` with key paths set in its file data, validated like a file (see :meth:`Scenario.with_values`)."""
    data = copy.deepcopy(scenario.data)
    # Only keys given a label are reported under it; the others under the file's name (as the docstring says).
    labels = {key: labels[key] for key in values if key in labels}
    for key, value in values.items():
        assign(data, key, value, label=labels.get(key, f"{scenario.source}: {key}"))
    check_depth(data, scenario.source)
    return build(data, source=scenario.source, default_name=scenario.name or "scenario", base_dir=scenario._base_dir,
                 source_bytes=scenario.source_bytes, labels=labels)
