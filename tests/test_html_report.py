"""The run folder's page (harness.report.html): markdown, figures, links, determinism, and a real browser."""

import base64
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import chromium_binary
from harness.cli import main
from harness.report.html import (
    INDEX_NAME,
    REPORT_PAGE_NOTE,
    index_html,
    markdown_to_html,
    register_index,
    verdict_counts,
    write_index_html,
)

ROOT = Path(__file__).resolve().parents[1]
#: The committed run folders that carry a page (each rebuilt by ``python -m harness report-html``).
COMMITTED = ("validation", "loop-angers", "loop-generalisation", "crossval", "crossval-faces",
             "reproduce-angers", "undeclared-effects")

REPORT = """# A run

Some text with `code <b>` and a [link](cases.csv), over
two lines.  **Result: PASS.**

## Table

| case | verdict |
|---|---|
| a | explained within noise |
| b | FAIL |

* first item
  continued
* second `item`

```
raw <text> here
```
"""


def _png(path, size=(12.0, 4.0), colour="tab:blue"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=size, dpi=100)
    ax.imshow(np.linspace(0, 1, 400).reshape(20, 20), cmap="viridis", aspect="auto")
    ax.plot([0, 19], [0, 19], color=colour)
    fig.savefig(path)
    plt.close(fig)


def _run_folder(folder: Path, figures: bool = True) -> Path:
    folder.mkdir(parents=True)
    (folder / "report.md").write_text(REPORT + "\nFiles: `fig.png`: the test figure; `cases.csv`: the cases.\n")
    (folder / "cases.csv").write_text("model,case,verdict\nm1,a,explained within noise\nm1,b,unexplained residual\n"
                                      "m1,c,unexplained residual\n")
    (folder / "plain.csv").write_text("x,y\n1,2\n")
    (folder / "surface_a.html").write_text("<html></html>")
    (folder / "run.json").write_text(json.dumps({"renders": [{"wall_s": 1.234567}]}))
    (folder / "exports" / "leaf1").mkdir(parents=True)
    (folder / "exports" / "leaf1" / "README.md").write_text("# leaf1\n")
    if figures:
        _png(folder / "fig.png")
    outputs = ["report.md", "cases.csv", "plain.csv", "surface_a.html"] + (["fig.png"] if figures else [])
    (folder / "manifest.json").write_text(json.dumps({"rerun": "python -m harness test", "outputs": outputs,
                                                       "renders": [{"cache_key": "k"}] * 3}, indent=2,
                                                      sort_keys=True) + "\n")
    return folder


def test_markdown_subset():
    out = markdown_to_html(REPORT)
    assert "<h1>A run</h1>" in out and "<h2>Table</h2>" in out
    assert "<p>Some text with <code>code &lt;b&gt;</code> and a <a href=\"cases.csv\">link</a>, over two lines." in out
    assert '<strong>Result: <span class="pass">PASS</span>.</strong>' in out
    assert "<thead><tr><th>case</th><th>verdict</th></tr></thead>" in out
    assert '<td><span class="fail">FAIL</span></td>' in out
    assert "<ul><li>first item continued</li><li>second <code>item</code></li></ul>" in out
    assert "<pre><code>raw &lt;text&gt; here</code></pre>" in out
    assert "<b>" not in out  # text is escaped, never passed through as markup


def test_markdown_underscores_and_lone_stars_stay_text():
    out = markdown_to_html("rmse_R_VIS and 2 * 3 * 4, *stressed*")
    assert out == "<p>rmse_R_VIS and 2 * 3 * 4, <em>stressed</em></p>"


def test_verdict_counts_per_model(tmp_path):
    folder = _run_folder(tmp_path / "run")
    assert verdict_counts(folder / "cases.csv") == [("verdict", "m1: explained within noise", 1),
                                                     ("verdict", "m1: unexplained residual", 2)]
    assert verdict_counts(folder / "plain.csv") == []


def test_page_holds_everything_of_the_folder_and_nothing_outside(tmp_path):
    folder = _run_folder(tmp_path / "run")
    page = write_index_html(folder).read_text()
    # the figure, embedded byte for byte, with the report's words as alt text
    data = re.search(r'<img src="data:image/png;base64,([^"]+)" alt="([^"]+)"', page)
    assert base64.b64decode(data.group(1)) == (folder / "fig.png").read_bytes()
    assert data.group(2) == "fig.png: the test figure"
    for link in ("cases.csv", "plain.csv", "surface_a.html", "exports/leaf1/README.md", "manifest.json", "report.md"):
        assert f'href="{link}"' in page
    assert "<td>python -m harness test</td>" in page  # the manifest's rerun line
    assert "m1: unexplained residual</td><td>2</td>" in page  # verdict counts
    assert "1.234567" not in page  # run.json: run-specific, left out
    hrefs = re.findall(r'(?:href|src)="([^"]+)"', page)
    assert hrefs and all(not re.match(r"[a-z]+://|//", h) for h in hrefs)  # no network resource
    assert f'href="{INDEX_NAME}"' not in page


def test_page_is_byte_identical_on_rebuild_and_independent_of_the_folder_name(tmp_path):
    first = write_index_html(_run_folder(tmp_path / "a")).read_bytes()
    (tmp_path / "a" / "run.json").write_text(json.dumps({"renders": [{"wall_s": 99.0}]}))
    assert write_index_html(tmp_path / "a").read_bytes() == first  # run.json changes nothing
    shutil.copytree(tmp_path / "a", tmp_path / ".staging-xyz")
    assert index_html(tmp_path / ".staging-xyz").encode() == first  # a writer's staging folder gives the same page
    # the reproduction's fits hold measured spectra and stay out of git: a clone rebuilds the page without them
    (tmp_path / "a" / "fits_multiple_physical.csv").write_text("leaf,R\na,0.1\n")
    assert write_index_html(tmp_path / "a").read_bytes() == first


def test_the_page_is_listed_in_the_manifest_once(tmp_path):
    folder = _run_folder(tmp_path / "run")
    assert register_index(folder) is True
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["outputs"][-1] == INDEX_NAME and manifest["report_page"] == REPORT_PAGE_NOTE
    text = (folder / "manifest.json").read_text()
    assert register_index(folder) is False and (folder / "manifest.json").read_text() == text
    (folder / "manifest.json").write_text('{"outputs": "x"}')
    with pytest.raises(ValueError, match="outputs"):
        register_index(folder)
    (folder / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        write_index_html(folder)


def test_report_html_command(tmp_path, capsys):
    folder = _run_folder(tmp_path / "run")
    assert main(["report-html", str(folder)]) == 0
    assert (folder / INDEX_NAME).is_file() and "wrote" in capsys.readouterr().out
    assert main(["report-html", str(tmp_path / "nowhere")]) == 2
    assert "no such run folder" in capsys.readouterr().err
    (folder / "manifest.json").write_text("{not json")
    assert main(["report-html", str(folder)]) == 2


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_pages_are_up_to_date(name):
    """Each committed page equals a rebuild from the committed files (else: python -m harness report-html)."""
    folder = ROOT / "results" / name
    assert (folder / INDEX_NAME).read_text() == index_html(folder), f"rebuild: python -m harness report-html {folder}"
    manifest = folder / "manifest.json"
    if manifest.is_file():
        assert INDEX_NAME in json.loads(manifest.read_text())["outputs"]


# --------------------------------------------------------------------------- in a browser


def _load(page: Path, shot: Path, tmp_path: Path) -> tuple[str, np.ndarray]:
    """Load ``page`` in headless Chromium: (its console log lines, the screenshot as an RGB array 0-1)."""
    from PIL import Image

    done = subprocess.run(
        [chromium_binary(), "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr", "--v=0",
         f"--user-data-dir={tmp_path / 'profile'}", "--hide-scrollbars", f"--screenshot={shot}",
         "--window-size=1280,2000", page.resolve().as_uri()],
        capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    console = [line for line in done.stderr.splitlines() if ":CONSOLE" in line or "Uncaught" in line]
    return "\n".join(console), np.asarray(Image.open(shot).convert("RGB"), dtype=float) / 255.0


def _image_rows(shot: np.ndarray) -> int:
    """Rows of the screenshot where more than 30% of the pixels are coloured (max - min channel > 0.2): where
    a figure is.  Text, tables and rules are black, grey or a thin blue link: measured on these pages, at
    most 16% of a row is coloured without the figure, 30-73% on its 307 rows with it."""
    coloured = (shot.max(axis=2) - shot.min(axis=2)) > 0.2
    return int((coloured.mean(axis=1) > 0.3).sum())


@pytest.mark.requires_chromium
def test_the_page_shows_its_figures_in_a_browser_without_console_errors(tmp_path):
    with_figures = write_index_html(_run_folder(tmp_path / "figures"))
    without = write_index_html(_run_folder(tmp_path / "none", figures=False))
    console, shot = _load(with_figures, tmp_path / "with.png", tmp_path)
    assert console == ""  # the page has no script: any console line is an error
    _, blank = _load(without, tmp_path / "without.png", tmp_path)
    # the figure (1200 x 400 px, shown 1168 px wide: its plot area about 300 rows) fills rows that the
    # image-less page does not have
    assert _image_rows(shot) > 250
    assert _image_rows(blank) == 0


@pytest.mark.requires_chromium
def test_the_browser_check_sees_a_script_error(tmp_path):
    """The console check is not blind: an uncaught error in a page shows in the log."""
    page = tmp_path / "broken.html"
    page.write_text("<!DOCTYPE html><html><body><p>x</p><script>throw new Error('broken page');</script></body></html>")
    console, _ = _load(page, tmp_path / "broken.png", tmp_path)
    assert "Uncaught Error: broken page" in console
