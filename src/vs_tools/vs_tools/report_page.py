"""A report page: figures saved with their text size on record, and the HTML page that shows them with a table.

Shared by every system's report (vs_tools.report, vs_tools.report_icaro). Figures are shown at their own
size, down to the window's width; tests/report_render.py lays the page out in headless Chromium and reads
each figure's smallest text from the record :func:`save_figure` leaves in the PNG.
"""
from __future__ import annotations

import html
from pathlib import Path


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


SMALLEST_TEXT_KEY = "Smallest text (pt)"


def save_figure(fig, path: Path, dpi: float, **savefig_kwargs) -> None:
    """``fig.savefig`` that records in the PNG its dpi and the size of its smallest text: what a check of the
    rendered page needs to tell how large that text appears on screen (tests/report_render.py)."""
    from matplotlib.text import Text

    fig.canvas.draw()  # tick labels get their text when drawn
    sizes = [t.get_fontsize() for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]
    fig.savefig(path, dpi=dpi, metadata={SMALLEST_TEXT_KEY: f"{min(sizes):g}"}, **savefig_kwargs)


def keep_figure(figures: list[tuple[str, str]], fig, out: Path, name: str, caption: str, dpi: float = 110) -> None:
    """Save ``fig`` as ``out/name`` (:func:`save_figure`, cropped to what it draws), close it, and list it with its
    caption in ``figures``, the report page's order."""
    save_figure(fig, out / name, dpi, bbox_inches="tight")
    pyplot().close(fig)
    figures.append((name, caption))


def _png_size(path: Path) -> tuple[int, int] | None:
    """Width and height of a PNG from its IHDR chunk (None for another kind of file)."""
    head = path.read_bytes()[:24] if path.is_file() else b""
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def _figure_html(out: Path, name: str, caption: str) -> str:
    # at its own size (one image pixel to a CSS pixel), down to the page's width on a narrow window: shrunk to a
    # fixed 640 px, a 1000-px figure's axis text went down to 6 px
    size = _png_size(out / name)
    width = f' style="width:{size[0]}px"' if size else ""
    dims = f' width="{size[0]}" height="{size[1]}"' if size else ""
    return (f'<figure{width}><img src="{html.escape(name)}"{dims} alt="{html.escape(caption)}">'
            f'<figcaption>{html.escape(caption)}</figcaption></figure>')


def write_html(out: Path, title: str, rows: list[tuple[str, str]], figures: list[tuple[str, str]], bag: Path) -> Path:
    table = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    figs = "\n".join(_figure_html(out, f, c) for f, c in figures)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1400px}}table{{border-collapse:collapse}}
th,td{{border:1px solid #ccc;padding:4px 10px;text-align:left}}code{{overflow-wrap:anywhere}}
figure{{display:inline-block;margin:1em 2em 1em 0;max-width:100%;vertical-align:top}}
img{{display:block;width:100%;height:auto}}figcaption{{font-size:90%;color:#444}}</style></head>
<body><h1>{html.escape(title)}</h1><p>Recording: <code>{html.escape(str(bag))}</code></p>
<table>{table}</table>
{figs}
</body></html>
"""
    path = out / "index.html"
    path.write_text(page)
    return path
