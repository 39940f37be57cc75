"""``bt-search validate``, ``leaves``, ``render`` and ``export``: tree files and the language."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bt_search.cli.common import EXIT_USAGE
from bt_search.errors import TreeError


def cmd_validate(args: argparse.Namespace) -> int:
    from bt_search.language.loader import load_tree

    status = 0
    for f in args.files:
        try:
            tree = load_tree(f)
            print(f"{f}: ok ({tree.name})")
        except TreeError as e:
            print(e, file=sys.stderr)
            status = EXIT_USAGE
    return status


def cmd_leaves(args: argparse.Namespace) -> int:
    from bt_search.language.reference import leaves_markdown, leaves_reference

    imports: list[str] = []
    if args.tree is not None:
        from bt_search.language.loader import load_tree

        imports = load_tree(args.tree).imports  # imports the tree's leaf modules
    make = leaves_markdown if args.markdown else leaves_reference
    print(make(imports, args.tree or ""), end="")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from bt_search.language.loader import load_tree
    from bt_search.language.params import parse_overrides
    from bt_search.language.render import ascii_tree, dot_tree

    tree = load_tree(args.file, parse_overrides(args.set or []))
    print(ascii_tree(tree.root))
    if args.output:
        Path(args.output).write_text(dot_tree(tree.root))
        print(f"wrote {args.output}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from bt_search.language.btcpp import export_btcpp_xml
    from bt_search.language.loader import load_tree
    from bt_search.language.params import parse_overrides

    text = export_btcpp_xml(load_tree(args.file, parse_overrides(args.set or [])))
    if args.output:
        Path(args.output).write_text(text)
        print(f"wrote {args.output}")
    else:
        print(text, end="")
    return 0


def add_tree_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``validate``, ``leaves``, ``render`` and ``export`` to the subcommands."""
    v = sub.add_parser(
        "validate",
        help="check tree files (YAML, or BehaviorTree.CPP .xml); errors as FILE:LINE:COL",
    )
    v.add_argument("files", nargs="+", metavar="FILE")
    v.set_defaults(func=cmd_validate)

    lv = sub.add_parser(
        "leaves",
        help="reference of every leaf and its arguments (TREE: also its imports' leaves)",
    )
    lv.add_argument(
        "tree", nargs="?", metavar="TREE", help="also list the leaves this tree's imports bring in"
    )
    lv.add_argument(
        "--markdown", action="store_true", help="as Markdown: docs/leaves.md (make docs)"
    )
    lv.set_defaults(func=cmd_leaves)

    r = sub.add_parser("render", help="print a tree as text (-o tree.dot for Graphviz)")
    r.add_argument("file", metavar="FILE")
    r.add_argument("-o", "--output", metavar="OUT.dot")
    r.add_argument("--set", action="append", metavar="K=V", help="override a param")
    r.set_defaults(func=cmd_render)

    e = sub.add_parser(
        "export", help="write a tree as BehaviorTree.CPP v4 XML (for Groot2; run/validate read it)"
    )
    e.add_argument("file", metavar="TREE")
    e.add_argument(
        "--format", choices=("btcpp-xml",), default="btcpp-xml", help="only btcpp-xml so far"
    )
    e.add_argument("-o", "--output", metavar="OUT.xml")
    e.add_argument("--set", action="append", metavar="K=V", help="override a param")
    e.set_defaults(func=cmd_export)
