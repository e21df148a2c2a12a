"""The README's and docs' examples run as written: every Python block executes (blocks of one file
share a namespace, as a reader runs them in order), a value written as `expr  # <literal>` is
checked, and every `hopper ...` command in a fenced block parses with the CLI."""

from __future__ import annotations

import ast
import re
import shlex
import textwrap
from pathlib import Path

import pytest

from hopper.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^( *)```(\w*)\n(.*?)^\1```", re.M | re.S)


def _blocks(path: Path, languages: tuple[str, ...]) -> list[str]:
    return [
        textwrap.dedent(m.group(3))
        for m in FENCE.finditer(path.read_text(encoding="utf-8"))
        if m.group(2) in languages
    ]


def _commands(path: Path) -> list[str]:
    """The `hopper ...` command lines of every fenced block, continuation lines joined."""
    commands = []
    for block in _blocks(path, ("", "bash", "sh", "console", "shell")):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.strip().removeprefix("$ ")
            if line.startswith("hopper "):
                commands.append(line)
    return commands


def _argv(command: str) -> list[str]:
    """The command's arguments, up to a shell operator or comment."""
    lexer = shlex.shlex(command, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    lexer.commenters = "#"
    words = []
    for word in lexer:
        if word and set(word) <= set("&|;<>()"):
            break
        words.append(word)
    return words[1:]


def _checked_statements(source: str) -> list[tuple[int, str, object]]:
    """(line, expression, expected value) for each line `expr  # <Python literal>`."""
    checks = []
    for number, line in enumerate(source.splitlines(), start=1):
        code, sep, comment = line.partition("  # ")
        if not sep or code.startswith(" "):
            continue
        try:
            expected = ast.literal_eval(comment.strip())
            ast.parse(code.strip(), mode="eval")
        except (ValueError, SyntaxError):
            continue
        checks.append((number, code.strip(), expected))
    return checks


PYTHON_DOCS = [p for p in DOCS if _blocks(p, ("python",))]


@pytest.mark.parametrize("path", PYTHON_DOCS, ids=[p.name for p in PYTHON_DOCS])
def test_python_examples_run_and_print_what_they_say(
    path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # the examples write their plots to the working folder
    namespace: dict[str, object] = {"__name__": "__doc_example__"}
    for block in _blocks(path, ("python",)):
        checks = {number: (code, expected) for number, code, expected in _checked_statements(block)}
        lines = block.splitlines()
        start = 0
        for number in sorted(checks):
            exec(compile("\n".join(lines[start : number - 1]), str(path), "exec"), namespace)
            code, expected = checks[number]
            value = eval(code, namespace)
            value = value.tolist() if hasattr(value, "tolist") else value
            assert value == expected, f"{path.name}: {code} gives {value!r}, the text says {expected!r}"
            start = number
        exec(compile("\n".join(lines[start:]), str(path), "exec"), namespace)


def test_the_python_examples_are_found() -> None:
    # README (the five-minute tour and the controller example), control.md, identify.md
    assert {p.name for p in PYTHON_DOCS} >= {"README.md", "control.md", "identify.md"}
    assert len(_blocks(ROOT / "README.md", ("python",))) >= 2


COMMANDS = [(p.name, c) for p in DOCS for c in _commands(p)]


@pytest.mark.parametrize(("doc", "command"), COMMANDS, ids=[f"{d}:{c[:50]}" for d, c in COMMANDS])
def test_documented_commands_parse(doc: str, command: str) -> None:
    args = build_parser().parse_args(_argv(command))  # argparse exits on an unknown option
    assert callable(args.func)


def test_every_subcommand_epilog_example_parses() -> None:
    parser = build_parser()
    subparsers = next(a for a in parser._actions if a.dest == "command")
    examples = 0
    for name, sub in subparsers.choices.items():
        for example in re.findall(r"example: (hopper .*)", sub.epilog or ""):
            args = build_parser().parse_args(_argv(example))
            assert args.command == name, example
            examples += 1
    assert examples >= 8


def test_the_command_extraction_handles_shell_syntax() -> None:
    assert _argv("hopper hil --pty --speed 1 &            # first line: the port") == [
        "hil",
        "--pty",
        "--speed",
        "1",
    ]
    assert _argv("hopper sweep 'a b.toml' --out x > log.txt") == ["sweep", "a b.toml", "--out", "x"]
    assert _checked_statements("f(x)  # [2]\nf(y)  # a comment\n  g()  # 3") == [(1, "f(x)", [2])]
    with pytest.raises(SystemExit):
        build_parser().parse_args(_argv("hopper simulate --no-such-option 1"))
