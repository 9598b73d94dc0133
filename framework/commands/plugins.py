"""``suturekit plugins``: every installed plugin by kind, with its parameters."""
from __future__ import annotations

import argparse
import json

from ..plugin import KINDS
from ..registry import default_registry, describe_params


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plugins", help="list installed plugins and their parameters", description="List every plugin by kind with each parameter's type, default, bounds and description.")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=main)


def plugin_table() -> dict[str, list[dict]]:
    registry = default_registry()
    table: dict[str, list[dict]] = {}
    for kind in KINDS:
        table[kind] = [
            {
                "name": cls.name,
                "module": cls.__module__,
                "description": cls.describe(),
                "per_view": cls.per_view,
                "inputs": {k: str(v.type) for k, v in cls.inputs.items()},
                "outputs": {k: str(v.type) for k, v in cls.outputs.items()},
                "params": describe_params(cls.Params),
            }
            for cls in registry.by_kind()[kind]
        ]
    return table


def main(args: argparse.Namespace) -> int:
    table = plugin_table()
    if args.json:
        print(json.dumps(table, indent=2, default=str))
        return 0
    for kind, plugins in table.items():
        print(f"{kind}s:")
        if not plugins:
            print("  (none installed)")
        for plug in plugins:
            print(f"  {plug['name']:<14} {plug['description']}  [{plug['module']}]")
            for prm in plug["params"]:
                bounds = ", ".join(f"{k} {v}" for k, v in prm["bounds"].items())
                bounds = f" ({bounds})" if bounds else ""
                print(f"      {prm['name']}: {prm['type']} = {json.dumps(prm['default'], default=str)}{bounds}  {prm['description']}")
    broken = default_registry().broken
    for name, reason in broken:
        print(f"broken entry point {name!r}: {reason}")
    return 0
