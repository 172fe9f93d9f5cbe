"""``darenerf-list``: every registered method, dataparser and component, with a one-line description."""

from __future__ import annotations

import dataclasses

import tyro

from darenerf_plugin import registry
from darenerf_plugin.cli.common import cli_errors

PROG = "darenerf-list"


@dataclasses.dataclass
class ListArgs:
    """List the registered methods, dataparsers and components (from the darenerf.* entry points)."""

    components: bool = False
    """Also list fields, plane parameterisations, models, datamanagers and samplers."""


def main(args: ListArgs) -> None:
    print("methods (darenerf-train METHOD):")
    for name, spec in registry.methods().items():
        print(f"  {name:<16} {spec.description} [{'/'.join(spec.scene_kinds)}]")
    print("dataparsers (--format NAME; detected from the folder's contents otherwise):")
    for name, spec in registry.dataparsers().items():
        print(f"  {name:<16} {spec.description}")
    if args.components:
        for group in registry.COMPONENT_GROUPS:
            if group == registry.DATAPARSER_GROUP:
                continue
            print(f"{group.removeprefix('darenerf.')}:")
            for name, obj in registry.load_all(group).items():
                print(f"  {name:<16} {registry.describe(obj)}")


def entrypoint() -> None:
    with cli_errors(PROG):
        main(tyro.cli(ListArgs, prog=PROG))


if __name__ == "__main__":
    entrypoint()
