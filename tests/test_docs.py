"""Every example in the docs that is code runs as written: Python from a file and from stdin, TOML through the parser,
command lines through the command's parser and, where they cost seconds, the command itself."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from conftest import ROOT, run_cli
from consensus_mj.cli import _parser
from consensus_mj.spec.scenario import parse_scenario

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"```(\w*)\n(.*?)```", flags=re.S)


def _blocks(language: str) -> list[tuple[str, str]]:
    """``(where, text)`` of every fenced block in ``language`` across the docs (where: ``file:line``)."""
    found = []
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        for match in FENCE.finditer(text):
            if match.group(1) == language:
                found.append((f"{path.name}:{text[: match.start()].count(chr(10)) + 1}", match.group(2)))
    return found


def _readme_scenario() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return FENCE.search(text, text.index("## Your own scenario")).group(2)


def _command_lines() -> list[tuple[str, list[str]]]:
    """Each ``consensus-mj ...`` command of the sh and console blocks, as argv (continuations joined, comments cut)."""
    lines = []
    for where, text in _blocks("sh") + _blocks("console"):
        for line in text.replace("\\\n", " ").splitlines():
            line = line.removeprefix("$ ").split("&&")[0] if "consensus-mj" in line.split("&&")[0] else line
            words = shlex.split(line, comments=True)
            if words[:1] == ["consensus-mj"]:
                lines.append((where, words[1:]))
    return lines


def test_the_docs_have_the_examples_these_tests_run():
    assert len(_blocks("python")) == 2  # the README's and the guide's
    assert len(_command_lines()) >= 10


PYTHON = _blocks("python")


@pytest.mark.slow
@pytest.mark.parametrize("where, code", PYTHON, ids=[w for w, _ in PYTHON])
@pytest.mark.parametrize("how", ["file", "stdin"])
def test_a_python_example_runs_as_written(where, code, how, tmp_path):
    """The script as printed, no ``__main__`` guard: ``python study.py`` and ``python - < study.py``."""
    script = tmp_path / "study.py"
    script.write_text(code, encoding="utf-8")
    command = [sys.executable, "study.py"] if how == "file" else [sys.executable, "-"]
    done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          stdin=script.open() if how == "stdin" else None)
    assert done.returncode == 0, f"{where} ({how}): {done.stderr[-2000:]}"
    if "run.write" in code:
        assert (tmp_path / "runs" / "mine" / "metrics.json").is_file()


TOML = [(w, t) for w, t in _blocks("toml")]


@pytest.mark.parametrize("where, text", TOML, ids=[w for w, _ in TOML])
def test_a_toml_example_is_valid(where, text):
    """A whole scenario parses; a fragment parses added to the README's scenario; the editor rule is valid TOML."""
    data = tomllib.loads(text)
    if "rule" in data:  # .taplo.toml: the schema `consensus-mj schema > consensus-mj.schema.json` writes
        assert data["rule"][0]["schema"]["path"] == "./consensus-mj.schema.json"
        return
    whole = text if "agents" in data else _readme_scenario() + "\n" + text
    if not data:  # the `#:schema` directive: a comment on the first line of a scenario
        whole = text + _readme_scenario()
    scenario = parse_scenario(whole, source=where)
    assert scenario.agents >= 1


COMMANDS = _command_lines()


@pytest.mark.parametrize("where, argv", COMMANDS, ids=[f"{w} {' '.join(a)[:40]}" for w, a in COMMANDS])
def test_a_command_line_of_the_docs_parses(where, argv):
    """Every command line the docs print is accepted by the command's parser (flags and their values)."""
    argv = [a for a in argv if not (a.startswith("[") or a.endswith("]"))]  # [--out DIR]: optional, as a synopsis
    args = _parser().parse_args(argv)
    assert args.command == argv[0]


# Commands of the docs that cost seconds, run as written (the others: hundreds of runs, a cluster, a viewer).
CHEAP = [argv for _, argv in COMMANDS if argv[0] in ("list", "run", "compare", "analyze", "check")
         and "--network" not in argv and "--seeds" not in argv]


@pytest.mark.slow
@pytest.mark.parametrize("argv", CHEAP, ids=[" ".join(a)[:50] for a in CHEAP])
def test_a_cheap_command_of_the_docs_runs(argv, tmp_path):
    if argv[0] == "check":  # on the README's scenario, where the guide's example reads my-scenarios/*.toml
        (tmp_path / "my-scenarios").mkdir()
        (tmp_path / "my-scenarios" / "my-first.toml").write_text(_readme_scenario())
        argv = [a if a != "my-scenarios/*.toml" else "my-scenarios/my-first.toml" for a in argv]
    done = run_cli(*argv, cwd=tmp_path)
    assert done.returncode == 0, done.stderr


@pytest.mark.slow
def test_the_readme_prints_what_the_run_prints(tmp_path):
    """The README's `consensus-mj run paper-case2-dobc --force` output: every line but the wall time, exactly."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    console = FENCE.search(text, text.index("## A minute of use")).group(2)
    shown = console.split("$ consensus-mj run paper-case2-dobc --force")[1].split("\n$ ")[0].splitlines()[1:]
    done = run_cli("run", "paper-case2-dobc", "--no-record", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    printed = done.stdout.splitlines()
    def same(line: str) -> str:
        return re.sub(r"wall .*", "wall", line).replace(", recording.rrd", "")
    assert [same(line) for line in shown] == [same(line) for line in printed]
