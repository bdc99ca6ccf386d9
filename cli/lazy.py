"""Lazy loading of the CLI's command modules (``catavs --help`` imports none of them).

:class:`LazyGroup` is the click group of ``catavs``: its commands are a table
``name -> ("module:attribute", "one-line help")`` (``cli/main.py:COMMANDS``). A command's module is
imported only when that command runs or shows its own help; the group's help lists the one-line
texts without importing anything. The attribute is a ``typer.Typer`` (a command group) or a
function (one command).
"""

from __future__ import annotations

import importlib

import typer
from typer import _click as click  # typer vendors its click
from typer.core import TyperCommand, TyperGroup, TyperOption

__all__ = ["LazyGroup", "load_command"]

_display_type_rich = TyperOption.display_type_rich


def _flag_display_type(self: TyperOption, ctx: click.Context) -> str | None:
    """No ``<bool>`` type beside a flag in the help: a flag takes no value."""
    return None if getattr(self, "is_flag", False) and self.metavar is None else _display_type_rich(self, ctx)


TyperOption.display_type_rich = _flag_display_type  # typer 0.29 shows flags as taking a <bool>


def load_command(name: str, target: str) -> click.Command:
    """The click command ``name`` built from ``target`` (``"module:attribute"``)."""
    module, _, attr = target.partition(":")
    obj = getattr(importlib.import_module(module), attr)
    if isinstance(obj, typer.Typer):
        cmd = typer.main.get_group(obj)
    else:
        single = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
        single.command(name, **getattr(obj, "typer_command_kwargs", {}))(obj)
        cmd = typer.main.get_command(single)
    cmd.name = name
    return cmd


class LazyGroup(TyperGroup):
    """A typer group whose commands come from :attr:`lazy_commands`, imported on first use."""

    lazy_commands: dict[str, tuple[str, str]] = {}

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._listing = False
        self._loaded: dict[str, click.Command] = {}

    def list_commands(self, ctx: click.Context) -> list[str]:
        eager = [n for n in super().list_commands(ctx) if n not in self.lazy_commands]
        return [*self.lazy_commands, *eager]  # the table's order: it reads as a tour

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.lazy_commands:
            return super().get_command(ctx, cmd_name)
        target, short = self.lazy_commands[cmd_name]
        if self._listing:  # the group's help: the one-line text, nothing imported
            return TyperCommand(cmd_name, help=short, short_help=short)
        if cmd_name not in self._loaded:
            self._loaded[cmd_name] = load_command(cmd_name, target)
        return self._loaded[cmd_name]

    def format_help(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        self._listing = True
        try:
            super().format_help(ctx, formatter)
        finally:
            self._listing = False
