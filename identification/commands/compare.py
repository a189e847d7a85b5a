"""``delta-calib compare``: two results side by side, per key the difference in std units."""

from __future__ import annotations

__all__ = ["register"]


def _cmd_compare(args) -> int:
    from identification.outputs.result_comparison import compare_files, format_comparison

    print(format_comparison(compare_files(args.a, args.b, args.threshold)))
    return 0


def register(sub) -> None:
    """Add ``compare`` to the ``delta-calib`` parser's sub-commands."""
    from identification.commands.option_types import finite

    p = sub.add_parser("compare", help="two results side by side: per key, the difference in std units")
    p.add_argument("a", help="result.json A")
    p.add_argument("b", help="result.json B")
    p.add_argument("--threshold", type=finite(above=0.0), default=3.0,
                   help="flag differences beyond this many combined std (default %(default)s)")
    p.set_defaults(run=_cmd_compare)
