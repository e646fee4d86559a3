"""Every ``catplan`` command's own help, nested actions included: a description, an example, and a usage
line that names every option (``catplan replan``'s hand-written usage had left out ``--timeout``)."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

import pytest

from planner import cli as planner_cli
from service.runtime.cli import add_service_commands


def leaf_parsers() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """(``catplan a b``, parser) for every command without sub-commands of its own."""

    def walk(name: str, parser: argparse.ArgumentParser) -> Iterator[tuple[str, argparse.ArgumentParser]]:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            yield name, parser
        for action in subs:
            for child, sub in action.choices.items():
                yield from walk(f"{name} {child}", sub)

    yield from walk("catplan", planner_cli.build_parser(add_service_commands))


LEAVES = dict(leaf_parsers())


def test_the_walk_finds_the_nested_actions() -> None:
    assert {"catplan solve", "catplan replan", "catplan db upgrade", "catplan keys create"} <= set(LEAVES)


@pytest.mark.parametrize("name", sorted(LEAVES))
def test_each_command_s_help_has_a_description_and_an_example(name: str) -> None:
    parser = LEAVES[name]
    text = parser.format_help()
    assert parser.description, name
    example = text.split("example", 1)
    assert len(example) == 2 and name in example[1], text


@pytest.mark.parametrize("name", sorted(LEAVES))
def test_each_command_s_usage_names_every_option(name: str) -> None:
    parser = LEAVES[name]
    usage = parser.format_usage()
    for action in parser._actions:
        if action.option_strings and not isinstance(action, argparse._HelpAction):
            longest = max(action.option_strings, key=len)
            assert longest in usage or action.option_strings[0] in usage, (name, longest, usage)
