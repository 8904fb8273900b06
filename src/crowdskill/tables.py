"""Plain aligned tables for people at a terminal (the JSON beside them is for tools)."""
from __future__ import annotations


def table(rows, headers=None):
    """``rows`` (lists of cells) as aligned text: numbers right-aligned, the rest left."""
    rows = [[_cell(c) for c in r] for r in rows]
    if headers:
        rows = [list(map(str, headers))] + rows
    if not rows:
        return ""
    width = [max(len(r[i]) for r in rows if i < len(r)) for i in range(max(map(len, rows)))]
    num = [all(_numeric(r[i]) for r in rows[1 if headers else 0:] if i < len(r))
           for i in range(len(width))]
    out = []
    for k, r in enumerate(rows):
        out.append("  ".join(c.rjust(w) if n else c.ljust(w)
                             for c, w, n in zip(r, width, num)).rstrip())
        if headers and k == 0:
            out.append("  ".join("-" * w for w in width))
    return "\n".join(out)


def _cell(c):
    if isinstance(c, float):
        return f"{c:.4g}"
    if isinstance(c, int) and not isinstance(c, bool):
        return f"{c:,}"
    return str(c)


def _numeric(s):
    try:
        float(s.replace(",", ""))
        return True
    except ValueError:
        return False
