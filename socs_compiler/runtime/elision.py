"""Long listings cut for a terminal: a chain of 1000 cells has lists of 9000 names.

``socs check`` and the summary of ``socs simulate`` show the first and the last
items of a long list, with the count of what they leave out; their ``--full``
options print everything.
"""

from __future__ import annotations

LIST_MAX = 64                   # items of a comma-separated list printed in full
LIST_HEAD, LIST_TAIL = 24, 8    # the items shown of a longer one


def listed(items: list[str], full: bool = False) -> str:
    """items joined by ', '; past LIST_MAX items (unless full) the first LIST_HEAD and
    the last LIST_TAIL, with '... (K more) ...' between them."""
    if full or len(items) <= LIST_MAX:
        return ", ".join(items)
    left = len(items) - LIST_HEAD - LIST_TAIL
    return ", ".join(items[:LIST_HEAD] + [f"... ({left} more) ..."] + items[-LIST_TAIL:])
