"""One self-contained HTML page per run folder: ``index.html``.

:func:`write_index_html` reads what a report writer left in a run folder (the
manifest, the markdown reports, the PNG figures, the CSV tables, the surface
viewers, per-leaf export folders) and writes ``index.html`` beside them: the
markdown converted (:func:`markdown_to_html`, the subset the reports use), each
figure embedded as a base64 ``<img>``, the tables, viewers and exports linked by
relative paths.  Nothing is fetched from the network, and the page depends only
on the folder's tracked files (not on its name, the time, or the untracked
``run.json``), so rebuilding it from the same files gives the same bytes.
:func:`register_index` lists the page in the folder's manifest (its ``outputs``
and a ``report_page`` entry saying how it is rebuilt):

    python -m harness report-html RUN_FOLDER
"""

from __future__ import annotations

import base64
import csv
import fnmatch
import html
import json
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from harness.report.manifest import write_manifest

__all__ = [
    "INDEX_NAME",
    "NEVER_COMMITTED",
    "REBUILD_COMMAND",
    "REPORT_PAGE_NOTE",
    "VERDICT_COLUMNS",
    "RunFolder",
    "index_html",
    "markdown_to_html",
    "register_index",
    "verdict_counts",
    "write_index_html",
]

INDEX_NAME = "index.html"
#: Files a run writes that never go into the repository, so the page leaves them out: the
#: reproduction's per-(leaf, wavelength) fits hold the measured spectra (.gitignore).  With
#: them listed, the page a run writes differs from the one its committed files rebuild.
NEVER_COMMITTED = ("fits_*.csv",)
#: How a run folder's page is rebuilt from its files (shown on the page and in the manifests).
REBUILD_COMMAND = "python -m harness report-html RUN_FOLDER"
#: The manifest entry of the writers that call :func:`write_index_html`.
REPORT_PAGE_NOTE = {"file": INDEX_NAME, "rebuild": REBUILD_COMMAND + " (re-reads the folder's files; no rerun)"}
#: CSV columns that hold a per-row verdict; the page counts their values.
VERDICT_COLUMNS = ("verdict", "unexplained", "result", "passed")
#: Markdown reports, in the order they appear on the page (then any other ``*.md``, by name).
_REPORT_ORDER = ("report.md", "summary.md")
#: Manifest entries shown as a table on the page (the rest: by name, in a collapsed list).
_MANIFEST_KEYS = ("rerun", "report_page", "harness_version", "python", "platform", "povray_version", "packages", "packages_loop",
                  "packages_crossval", "source", "inputs", "note", "parameter_sets", "parameters_sha256",
                  "scene_files_sha256", "seed", "wall_seconds", "jobs")
_LONG_VALUE = 300  # characters: a longer manifest value is summarised, not printed

_CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:16px auto;padding:0 16px;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:2px}
table{border-collapse:collapse;margin:8px 0;font-size:0.85em;display:block;overflow-x:auto}
th,td{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}th{background:#f3f3f3}
code{background:#f3f3f3;padding:0 3px;word-break:break-word}pre{background:#f3f3f3;padding:8px;overflow-x:auto}
figure{margin:12px 0}figure img{max-width:100%;height:auto;border:1px solid #ddd}figcaption{font-size:0.9em;color:#555}
.pass{color:#060;font-weight:bold}.fail{color:#a00;font-weight:bold}section.report{margin-bottom:24px}
.meta td:first-child{white-space:nowrap;font-weight:bold}"""


@dataclass(frozen=True)
class RunFolder:
    """What a run folder holds, by kind; each list of names sorted (reports in :data:`_REPORT_ORDER` first).

    Attributes
    ----------
    reports, figures, tables, viewers : list of str
        File names of the markdown reports, PNG figures, CSV tables and HTML views (``index.html`` excepted).
    exports : list of str
        ``exports/<leaf>/README.md`` paths, relative to the folder.
    manifest : dict or None
        ``manifest.json``, where there is one.
    """

    reports: list[str]
    figures: list[str]
    tables: list[str]
    viewers: list[str]
    exports: list[str]
    manifest: dict | None

    @classmethod
    def scan(cls, folder) -> "RunFolder":
        """The folder's files (not hidden ones, not ``run.json``: it differs between runs of one command;
        not :data:`NEVER_COMMITTED`: a clone of the repository lacks them)."""
        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: no such run folder")
        names = sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")
                       and not any(fnmatch.fnmatchcase(p.name, pattern) for pattern in NEVER_COMMITTED))
        md = [n for n in names if n.endswith(".md")]
        reports = [n for n in _REPORT_ORDER if n in md] + [n for n in md if n not in _REPORT_ORDER]
        exports = sorted(str(p.relative_to(folder)) for p in (folder / "exports").glob("*/README.md"))
        manifest = None
        if (folder / "manifest.json").is_file():
            try:
                manifest = json.loads((folder / "manifest.json").read_text())
            except json.JSONDecodeError as err:
                raise ValueError(f"{folder / 'manifest.json'}: not JSON ({err})") from err
        return cls(reports=reports, figures=[n for n in names if n.lower().endswith(".png")],
                   tables=[n for n in names if n.endswith(".csv")],
                   viewers=[n for n in names if n.endswith(".html") and n != INDEX_NAME],
                   exports=[e.replace("\\", "/") for e in exports], manifest=manifest)


# --------------------------------------------------------------------------- markdown

_TABLE_RULE = re.compile(r"^\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*$")
_BULLET = re.compile(r"^\s{0,3}([-*+]|\d+\.)\s+(.*)$")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def _inline(text: str) -> str:
    """HTML of one line of markdown text: code spans, images, links, bold, italics; the rest escaped."""
    spans: list[str] = []

    def keep(fragment: str) -> str:
        spans.append(fragment)
        return f"\x00{len(spans) - 1}\x00"

    text = re.sub(r"`([^`]+)`", lambda m: keep(f"<code>{html.escape(m.group(1))}</code>"), text)
    text = re.sub(r"!\[([^\]]*)\]\(([^)\s]+)\)", lambda m: keep(
        f'<img src="{html.escape(m.group(2))}" alt="{html.escape(m.group(1))}">'), text)
    text = re.sub(r"\[([^\]]+)\]\(([^)\s]+)\)", lambda m: keep(
        f'<a href="{html.escape(m.group(2))}">{_inline(m.group(1))}</a>'), text)
    text = html.escape(text, quote=False)
    text = re.sub(r"\*\*(?=\S)(.+?)(?<=\S)\*\*", r"<strong>\1</strong>", text)
    text = re.sub(r"(?<![\w*])\*(?=[^\s*])([^*]+?)(?<=\S)\*(?![\w*])", r"<em>\1</em>", text)
    text = re.sub(r"\bPASS\b", '<span class="pass">PASS</span>', text)
    text = re.sub(r"\bFAIL\b", '<span class="fail">FAIL</span>', text)
    return re.sub("\x00(\\d+)\x00", lambda m: spans[int(m.group(1))], text)


def _cells(line: str) -> list[str]:
    line = line.strip()
    if line.startswith("|"):
        line = line[1:]
    if line.endswith("|") and not line.endswith("\\|"):
        line = line[:-1]
    return [c.strip() for c in re.split(r"(?<!\\)\|", line)]


def markdown_to_html(text: str) -> str:
    """HTML of the markdown the reports are written in.

    The subset: ATX headings (``#`` .. ``######``), paragraphs, pipe tables
    (a header line, a ``|---|`` rule, rows), bullet and numbered lists (one
    level; indented lines continue an item), fenced code blocks, horizontal
    rules, and inline code spans, links, images, ``**bold**`` and ``*italics*``.
    Everything else is text, escaped.

    Parameters
    ----------
    text : str
        Markdown.

    Returns
    -------
    str
        HTML fragments, one block per line.
    """
    lines = text.splitlines()
    out: list[str] = []
    paragraph: list[str] = []

    def flush() -> None:
        if paragraph:
            out.append("<p>" + _inline(" ".join(s.strip() for s in paragraph)) + "</p>")
            paragraph.clear()

    i = 0
    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        if not stripped:
            flush()
            i += 1
        elif stripped.startswith("```"):
            flush()
            j = i + 1
            while j < len(lines) and not lines[j].strip().startswith("```"):
                j += 1
            out.append("<pre><code>" + html.escape("\n".join(lines[i + 1:j])) + "</code></pre>")
            i = j + 1
        elif m := _HEADING.match(line):
            flush()
            level = len(m.group(1))
            out.append(f"<h{level}>{_inline(m.group(2))}</h{level}>")
            i += 1
        elif re.fullmatch(r"(-{3,}|\*{3,}|_{3,})", stripped) and not paragraph:
            out.append("<hr>")
            i += 1
        elif stripped.startswith("|") and i + 1 < len(lines) and _TABLE_RULE.match(lines[i + 1].strip()):
            flush()
            header = _cells(line)
            rows = []
            i += 2
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append(_cells(lines[i]))
                i += 1
            out.append("<table><thead><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in header) + "</tr></thead>")
            out.append("<tbody>" + "".join(
                "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row) + "</tr>" for row in rows) + "</tbody></table>")
        elif (m := _BULLET.match(line)) and not paragraph:
            ordered = m.group(1)[0].isdigit()
            items = []
            while i < len(lines) and (m := _BULLET.match(lines[i])) and m.group(1)[0].isdigit() == ordered:
                item = [m.group(2)]
                i += 1
                while i < len(lines) and lines[i].startswith((" ", "\t")) and lines[i].strip() \
                        and not _BULLET.match(lines[i]):
                    item.append(lines[i].strip())
                    i += 1
                items.append("<li>" + _inline(" ".join(item)) + "</li>")
            tag = "ol" if ordered else "ul"
            out.append(f"<{tag}>" + "".join(items) + f"</{tag}>")
        elif stripped.startswith(">"):
            flush()
            quote = []
            while i < len(lines) and lines[i].strip().startswith(">"):
                quote.append(lines[i].strip()[1:].lstrip())
                i += 1
            out.append("<blockquote>" + markdown_to_html("\n".join(quote)) + "</blockquote>")
        else:
            paragraph.append(line)
            i += 1
    flush()
    return "\n".join(out)


# --------------------------------------------------------------------------- page parts


def verdict_counts(path) -> list[tuple[str, str, int]]:
    """Per verdict column of a CSV (:data:`VERDICT_COLUMNS`): ``(column, value, rows)``, by column then value.

    Where the table has a ``model`` column, the value is prefixed ``"<model>: "``.
    """
    with Path(path).open(newline="") as stream:
        reader = csv.DictReader(stream)
        columns = [c for c in (reader.fieldnames or []) if c in VERDICT_COLUMNS]
        if not columns:
            return []
        counts: Counter = Counter()
        for row in reader:
            prefix = f"{row['model']}: " if "model" in row and row["model"] else ""
            for c in columns:
                counts[(c, prefix + (row[c] or "-"))] += 1
    return [(c, v, n) for (c, v), n in sorted(counts.items())]


def _figure_caption(name: str, markdown_texts: list[str]) -> str:
    """What the reports say a figure shows (text after ``name``: up to ; or .), else the file name."""
    for text in markdown_texts:
        m = re.search(r"`" + re.escape(name) + r"`\s*:\s*([^;`\n]+?)(?:;|\.\s|\.$|$)", text, re.M)
        if m:
            return m.group(1).strip()
    return name


def _manifest_value(value) -> str:
    if isinstance(value, dict) and all(not isinstance(v, (dict, list)) for v in value.values()):
        text = "; ".join(f"{k}: {v}" for k, v in value.items())
    elif isinstance(value, list) and all(not isinstance(v, (dict, list)) for v in value):
        text = ", ".join(map(str, value))
    else:
        text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    if len(text) > _LONG_VALUE:
        size = f"{len(value)} entries" if isinstance(value, (list, dict)) else f"{len(text)} characters"
        return f"<em>{size}; see manifest.json</em>"
    return html.escape(text)


def _manifest_section(manifest: dict | None) -> list[str]:
    if manifest is None:
        return ["<h2>Run</h2>", "<p>No <code>manifest.json</code> in this folder: the report below says how it "
                "was made.</p>"]
    rows = [(k, manifest[k]) for k in _MANIFEST_KEYS if k in manifest]
    out = ["<h2>Run</h2>", '<p>From <a href="manifest.json">manifest.json</a>. Run-specific fields (cache hits, '
           "wall time of each render) stay in the untracked <code>run.json</code> and are not shown, so that this "
           "page is the same after a rerun.</p>", '<table class="meta"><tbody>']
    out += [f"<tr><td>{html.escape(k)}</td><td>{_manifest_value(v)}</td></tr>" for k, v in rows]
    out.append("</tbody></table>")
    rest = sorted(k for k in manifest if k not in _MANIFEST_KEYS)
    if rest:
        out.append("<details><summary>Other manifest entries</summary><table class=\"meta\"><tbody>")
        out += [f"<tr><td>{html.escape(k)}</td><td>{_manifest_value(manifest[k])}</td></tr>" for k in rest]
        out.append("</tbody></table></details>")
    return out


def _title(folder: Path, run: RunFolder) -> str:
    for name in run.reports:
        for line in (folder / name).read_text().splitlines():
            if m := _HEADING.match(line):
                return re.sub(r"[`*]", "", m.group(2))
    return "Run report"


def index_html(folder) -> str:
    """The text of ``index.html`` for ``folder`` (see the module docstring); nothing is written.

    Parameters
    ----------
    folder : path
        A run folder, as a report writer leaves it.

    Returns
    -------
    str
        One HTML page, with no reference outside the folder.
    """
    folder = Path(folder)
    run = RunFolder.scan(folder)
    texts = [(folder / n).read_text() for n in run.reports]
    title = _title(folder, run)
    body = [f"<h1>{html.escape(title)}</h1>",
            f"<p>Rebuild this page from the folder's files: <code>{html.escape(REBUILD_COMMAND)}</code>.</p>"]
    verdicts = [(name, verdict_counts(folder / name)) for name in run.tables]
    verdicts = [(name, v) for name, v in verdicts if v]
    body += _manifest_section(run.manifest)
    if verdicts:
        body += ["<h2 id=\"verdicts\">Verdicts</h2>", "<p>Rows per verdict value, counted from the tables "
                 "(the reports below give the criteria).</p>",
                 "<table><thead><tr><th>table</th><th>column</th><th>value</th><th>rows</th></tr></thead><tbody>"]
        body += [f"<tr><td><a href=\"{html.escape(name)}\">{html.escape(name)}</a></td><td>{html.escape(c)}</td>"
                 f"<td>{_inline(v)}</td><td>{n}</td></tr>" for name, counts in verdicts for c, v, n in counts]
        body.append("</tbody></table>")
    for name, text in zip(run.reports, texts):
        body += [f'<section class="report"><p><a href="{html.escape(name)}">{html.escape(name)}</a></p>',
                 markdown_to_html(text), "</section>"]
    if run.figures:
        body.append("<h2 id=\"figures\">Figures</h2>")
        for name in run.figures:
            data = base64.b64encode((folder / name).read_bytes()).decode("ascii")
            caption = _figure_caption(name, texts)
            alt = name if caption == name else f"{name}: {caption}"
            body.append(f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(alt)}">'
                        f'<figcaption><a href="{html.escape(name)}">{html.escape(name)}</a>'
                        + ("" if caption == name else f": {html.escape(caption)}") + "</figcaption></figure>")
    for heading, names in (("Tables", run.tables), ("Surface viewers", run.viewers), ("Exports", run.exports)):
        if names:
            body.append(f"<h2 id=\"{heading.lower().replace(' ', '-')}\">{heading}</h2><ul>")
            body += [f'<li><a href="{html.escape(n)}">{html.escape(n)}</a>{_table_note(folder / n)}</li>'
                     for n in names]
            body.append("</ul>")
    head = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style></head><body>"]
    return "\n".join(head + body + ["</body></html>"]) + "\n"


def _table_note(path: Path) -> str:
    """`` (N rows: columns)`` of a CSV; nothing for other files."""
    if path.suffix != ".csv":
        return ""
    with path.open(newline="") as stream:
        reader = csv.reader(stream)
        header = next(reader, [])
        rows = sum(1 for _ in reader)
    shown = ", ".join(header[:8]) + (", ..." if len(header) > 8 else "")
    return f" ({rows} rows: {html.escape(shown)})"


def register_index(folder) -> bool:
    """List ``index.html`` in the folder's ``manifest.json`` (``outputs`` and ``report_page``); whether it changed.

    So that the harness knows the page as one of its own outputs (a rerun replaces
    it with the folder) and the manifest says how it is rebuilt.  A folder without
    a manifest is left alone.
    """
    path = Path(folder) / "manifest.json"
    if not path.is_file():
        return False
    manifest = RunFolder.scan(folder).manifest
    outputs = manifest.get("outputs")
    if not isinstance(outputs, list):
        raise ValueError(f"{path}: 'outputs' is not a list of file names")
    changed = INDEX_NAME not in outputs or manifest.get("report_page") != REPORT_PAGE_NOTE
    if changed:
        manifest["outputs"] = outputs + ([] if INDEX_NAME in outputs else [INDEX_NAME])
        manifest["report_page"] = dict(REPORT_PAGE_NOTE)
        write_manifest(path, manifest)  # run.json, if any, is not touched
    return changed


def write_index_html(folder) -> Path:
    """Write :func:`index_html` of ``folder`` to ``folder/index.html`` (after :func:`register_index`); its path.

    Call it last, when everything else of the run is written: the page embeds
    and lists what is there.
    """
    register_index(folder)
    path = Path(folder) / INDEX_NAME
    path.write_text(index_html(folder), encoding="utf-8")
    return path
