"""Opens a built docs page in a headless Chromium and reports how large each figure is shown.

The browser is Qt WebEngine (Chromium), from PyPI: ``pip install PyQt6 PyQt6-WebEngine`` in a
separate venv (not a dependency of the project). Playwright's and Puppeteer's browsers download
from CDNs at install time; this wheel carries its own. Every image of the page is printed with
its natural and shown width and the scale between them, and ``--shots`` saves a screenshot of the
window at each figure whose path or alt text contains one of the given strings (Sphinx renames the files it
copies into ``_images/``; the alt text is the Markdown's).

A figure of ``studies/report.py`` draws its text at 8-10 pt at 110 dpi; shown at a scale of at
least 0.75 that is 9-11 px, about the size of the page's own small print.

Usage::

    python -m sphinx -b html docs docs/_build/html
    QT_QPA_PLATFORM=offscreen python studies/page_check.py docs/_build/html/results/evidence-3.html \\
        --shots "Evidence III, task" "Evidence III, coverage" --out /tmp/shots
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

IMAGES = """JSON.stringify(Array.from(document.images).map(i => ({src: i.getAttribute('src'), alt: i.alt,
  shown: i.width, natural: i.naturalWidth, top: Math.round(i.getBoundingClientRect().top + window.scrollY)})))"""


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("page", type=pathlib.Path)
    parser.add_argument("--width", type=int, default=1280, help="window width in px (a laptop's browser)")
    parser.add_argument("--height", type=int, default=900)
    parser.add_argument("--shots", nargs="*", default=[], help="save a screenshot at the first image whose src or alt contains each")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("."))
    args = parser.parse_args(argv)
    if not args.page.is_file():
        parser.error(f"page={args.page}: expected a built HTML file (build the docs first)")

    from PyQt6.QtCore import QSize, QTimer, QUrl
    from PyQt6.QtWebEngineWidgets import QWebEngineView
    from PyQt6.QtWidgets import QApplication

    app = QApplication(sys.argv[:1])
    view = QWebEngineView()
    view.resize(QSize(args.width, args.height))
    pending, failed = [], []

    def next_shot():
        if not pending:
            app.quit()
            return
        name, top = pending.pop(0)
        # Scrolling repaints asynchronously: wait before grabbing the window.
        view.page().runJavaScript(f"window.scrollTo(0, {max(0, top - 40)})",
                                  lambda _: QTimer.singleShot(3000, lambda: save(name)))

    def save(name):
        path = args.out / f"{name.replace('/', '_')}.png"
        view.grab().save(str(path))
        print(f"screenshot: {path}")
        next_shot()

    def report(result):
        images = json.loads(result)
        print(f"{'image':28} {'alt':44} {'natural':>8} {'shown':>6} {'scale':>6}")
        for image in images:
            scale = image["shown"] / image["natural"] if image["natural"] else float("nan")
            print(f"{image['src']:28} {image['alt'][:44]:44} {image['natural']:8d} {image['shown']:6d} {scale:6.2f}")
        for wanted in args.shots:
            found = [i for i in images if wanted in i["src"] or wanted in i["alt"]]
            if not found:
                failed.append(wanted)
            pending.extend((wanted, i["top"]) for i in found[:1])
        next_shot()

    def loaded(ok):
        if not ok:
            failed.append(str(args.page))
            app.quit()
            return
        QTimer.singleShot(2000, lambda: view.page().runJavaScript(IMAGES, report))

    args.out.mkdir(parents=True, exist_ok=True)
    view.loadFinished.connect(loaded)
    view.load(QUrl.fromLocalFile(str(args.page.resolve())))
    view.show()
    QTimer.singleShot(120_000, app.quit)
    app.exec()
    if failed:
        raise SystemExit(f"not found or not loaded: {failed}")


if __name__ == "__main__":
    main()
