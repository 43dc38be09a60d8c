"""A report page as a reader sees it: rendered by headless Chromium, then checked for what a reader trips over.

Chromium loads a copy of the page (a ``<base>`` pointing at the report's folder, so the page's own files are
untouched) with a script that measures the laid-out page once everything has loaded; ``--dump-dom`` hands the
measurements back in the serialised DOM. No WebSocket, no new Python package.

The legibility rule: a figure's smallest text, as displayed, is at least ``MIN_TEXT_PX`` CSS pixels. A PNG
saved by ``vs_tools.report_page.save_figure`` carries its dpi and its smallest font size (pt); that text is
``pt * dpi / 72`` pixels in the image and ``displayed width / natural width`` times that on the page.
9 px (6.75 pt at CSS's 96 px per inch) is the smallest size print uses for footnotes and axis labels: below
it a sans-serif's x-height is under 5 px and 3/8, 6/9 and 1/7 blur into each other on a laptop screen.
"""
from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlparse

MIN_TEXT_PX = 9.0
LAPTOP_VIEWPORT = (1366, 768)  # the commonest laptop screen; 1280 x 800 is checked too by test_report_render
# without the networking flags Chromium reaches for Google's services on a closed network and waits
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars"]
_RESULT_ID = "vs-render-result"
# runs at the window's load event, when every image has loaded or failed: the layout is final
_MEASURE = """<script>
window.addEventListener("load", () => {
  const doc = document.documentElement, width = doc.clientWidth;
  const box = e => e.getBoundingClientRect();
  const out = {viewport: [window.innerWidth, window.innerHeight], clientWidth: width, scrollWidth: doc.scrollWidth,
    images: [...document.images].map(i => ({src: i.src, complete: i.complete, naturalWidth: i.naturalWidth,
      naturalHeight: i.naturalHeight, width: box(i).width, height: box(i).height, left: box(i).left,
      right: box(i).right})),
    tables: [...document.querySelectorAll("table")].map(t => ({rows: t.rows.length,
      filled: [...t.querySelectorAll("th, td")].filter(c => c.textContent.trim()).length,
      cells: t.querySelectorAll("th, td").length, right: box(t).right})),
    // an element's own box or its content (a long line in a <pre>) past the window's edge
    overflowing: [...document.body.querySelectorAll("*")]
      .filter(e => Math.max(box(e).right, box(e).left + e.scrollWidth) > width + 0.5 || box(e).left < -0.5)
      .map(e => e.tagName.toLowerCase() + (e.getAttribute("src") ? "[" + e.getAttribute("src") + "]" : ""))};
  const pre = document.createElement("pre");
  pre.id = "%s";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>""" % _RESULT_ID


def chromium() -> str | None:
    """The Chromium executable on this machine, or None."""
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)


@dataclass
class Rendering:
    """What Chromium laid out: the page's measurements and, per image, its smallest text as displayed."""

    page: Path
    viewport: tuple[int, int]
    measured: dict
    text_px: dict[str, float]   # image file name -> smallest text on screen (CSS px)

    def problems(self, min_text_px: float = MIN_TEXT_PX) -> list[str]:
        """What a reader would trip over, one line each; empty when the page reads well."""
        m, out = self.measured, []
        if not m["images"]:
            out.append("the page has no image")
        for img in m["images"]:
            name = Path(unquote(urlparse(img["src"]).path)).name
            if not img["complete"] or img["naturalWidth"] == 0:
                out.append(f"{name}: did not load")
            elif name in self.text_px and self.text_px[name] < min_text_px:
                out.append(f"{name}: shown {img['width']:.0f} px wide of its {img['naturalWidth']} px, so its "
                           f"smallest text is {self.text_px[name]:.1f} px on screen (at least {min_text_px:g})")
        if m["scrollWidth"] > m["clientWidth"]:
            out.append(f"the page is {m['scrollWidth']} px wide in a {m['clientWidth']} px window "
                       f"(overflowing: {', '.join(m['overflowing'][:5])})")
        if not m["tables"]:
            out.append("the page has no table")
        for i, table in enumerate(m["tables"]):
            if table["rows"] == 0 or table["filled"] < table["cells"]:
                out.append(f"table {i + 1}: {table['rows']} rows, {table['cells'] - table['filled']} empty cells")
        return out


def figure_text_px(png: Path) -> float:
    """Pixels of the figure's smallest text in its PNG: the size and dpi that save_figure wrote in it."""
    from PIL import Image

    from vs_tools.report_page import SMALLEST_TEXT_KEY

    with Image.open(png) as im:
        info = dict(im.info)
    if SMALLEST_TEXT_KEY not in info or "dpi" not in info:
        raise AssertionError(f"{png} carries no '{SMALLEST_TEXT_KEY}' or dpi: save it with vs_tools.report."
                             "save_figure, which records them")
    return float(info[SMALLEST_TEXT_KEY]) * float(info["dpi"][0]) / 72.0


def render(page: Path, viewport: tuple[int, int] = LAPTOP_VIEWPORT, timeout: float = 60.0) -> Rendering:
    """Lay ``page`` (an HTML file) out in headless Chromium at ``viewport`` (CSS px) and measure it."""
    exe = chromium()
    if exe is None:
        raise FileNotFoundError("chromium is not installed")
    page = Path(page).resolve()
    text = page.read_text()
    base = f'<base href="{page.parent.as_uri()}/">'
    text = re.sub(r"<head[^>]*>", lambda h: h.group(0) + base, text, count=1)
    text = text.replace("</body>", _MEASURE + "</body>") if "</body>" in text else text + _MEASURE
    with tempfile.TemporaryDirectory(prefix="report_render_") as tmp:
        copy = Path(tmp) / "page.html"
        copy.write_text(text)
        proc = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp}/profile",
                               f"--window-size={viewport[0]},{viewport[1]}", "--dump-dom", copy.as_uri()],
                              capture_output=True, text=True, timeout=timeout)
    found = re.search(rf'<pre id="{_RESULT_ID}">(.*?)</pre>', proc.stdout, re.S)
    if proc.returncode != 0 or not found:
        raise RuntimeError(f"chromium rendered no measurements of {page} (exit {proc.returncode}): "
                           f"{proc.stderr[-2000:]}")
    measured = json.loads(html.unescape(found.group(1)))
    text_px = {}
    for img in measured["images"]:
        png = Path(unquote(urlparse(img["src"]).path))
        if img["naturalWidth"] and png.suffix == ".png":
            text_px[png.name] = figure_text_px(png) * img["width"] / img["naturalWidth"]
    return Rendering(page, viewport, measured, text_px)


def check_report(page: Path, viewport: tuple[int, int] = LAPTOP_VIEWPORT) -> Rendering:
    """Render ``page`` and fail with every problem a reader would meet; the rendering, for further checks.

    Without Chromium the test is skipped here: call it last, after the test's other checks have passed."""
    import pytest

    if chromium() is None:
        pytest.skip(f"chromium is not installed: {page} not rendered")
    rendering = render(page, viewport)
    problems = rendering.problems()
    assert not problems, f"{page} at {viewport[0]}x{viewport[1]}:\n  " + "\n  ".join(problems)
    return rendering
