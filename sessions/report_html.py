"""The session report as one self-contained HTML document (inline CSS and SVG, no external reference)."""

from __future__ import annotations

import html

from .figures import to_svg
from .report import Progress, Report, no_progress
from .report_content import figure_prims, method_note, result_headers, sections, simulated, summary
from .report_text import Texts

_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:2em auto;max-width:72em;padding:0 1em;color:#111}
h1{font-size:1.5em;margin-bottom:.1em}h2{font-size:1.2em;border-bottom:1px solid #999;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:.2em .5em;text-align:left}
th{background:#eee;hyphens:none;word-break:keep-all;overflow-wrap:normal}.warn{color:#a00}
.small{font-size:.85em;color:#444}svg{max-width:100%;height:auto}
.sim{border:3px solid #b00;color:#b00;font-weight:bold;padding:.4em .8em;margin:.6em 0;font-size:1.1em}
.kv th{width:9em;background:#f6f6f6}.notes{white-space:pre-wrap;border:1px solid #ccc;padding:.4em .6em}
.summary{page-break-after:always;break-after:page}
.results{width:100%;font-size:.92em}.results td:last-child{min-width:14em}
"""


def _esc(v: object) -> str:
    return html.escape("" if v is None else str(v))


def _table(headers: list[str], rows: list[list[str]], cls: str = "") -> str:
    h = "".join(f"<th>{_esc(x)}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td>{_esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def _html_summary(rep: Report, tx: Texts) -> list[str]:
    sm = summary(rep, tx)
    parts = ['<section class="summary">', f"<h2>{_esc(tx('summary'))}</h2>"]
    if simulated(rep.session["plant"]):
        parts.append(f'<p class="sim">{_esc(tx("simulated"))}: {_esc(tx("simulated_note"))}</p>')
    parts.append('<table class="kv">' + "".join(f"<tr><th>{_esc(k)}</th><td>{_esc(v)}</td></tr>"
                                                for k, v in sm["kv"]) + "</table>")
    parts.append(f"<h3>{_esc(tx('results'))}</h3>")
    parts.append(_table(result_headers(tx), sm["results"], "results"))
    parts.append(f"<h3>{_esc(tx('settings'))}</h3><p>{_esc(sm['settings'])}</p>")
    parts.append(f"<p><b>{_esc(tx('vs_table_i'))}:</b> " + (
        "</p><ul>" + "".join(f"<li>{_esc(d)}</li>" for d in sm["diffs"]) + "</ul>" if sm["diffs"]
        else f"{_esc(tx('as_table_i'))}</p>"))
    parts.append(f"<p><b>{_esc(tx('marks'))}:</b> {_esc(sm['marks'])}</p>")
    parts.append(f"<p><b>{_esc(tx('suggestions'))}:</b> {_esc(sm['suggestions'])}</p>")
    parts.append(f"<p><b>{_esc(tx('safety_summary'))}:</b> {_esc(sm['safety'])}</p>")
    for title, text in sm["notes"]:
        parts.append(f"<h3>{_esc(title)}</h3><div class=notes>{_esc(text or tx('notes_empty'))}</div>")
    parts.append("</section>")
    return parts


def render_html(rep: Report, progress: Progress = no_progress, lang: str = "en") -> str:
    """The report as one self-contained HTML document (inline CSS and SVG), in ``lang``."""
    tx = Texts(lang)
    secs = sections(rep, tx)
    sim = f" · {tx('simulated')}" if simulated(rep.session["plant"]) else ""
    parts = [f"<!doctype html><html lang={lang}><head><meta charset=utf-8><title>kneetune: {_esc(tx('title'))} "
             f"{_esc(tx('subtitle', code=rep.subject['code'], session=rep.session['id']))}{_esc(sim)}</title>"
             f"<style>{_CSS}</style></head><body>",
             f"<h1>{_esc(tx('title'))}: {_esc(tx('subtitle', code=rep.subject['code'], session=rep.session['id']))}"
             f"</h1>",
             f"<p class=small>{_esc(tx('generated', when=tx.when(rep.generated_at), software=rep.software))}</p>",
             *_html_summary(rep, tx), f"<h2>{_esc(tx('data_pages'))}</h2>"]
    for i, (title, headers, rows) in enumerate(secs):
        parts.append(f"<h2>{_esc(title)}</h2>")
        parts.append(_table(headers, rows, "t" + str(i)))
        if i == 3:   # after the Table IV analogue
            parts.append(f"<p class=small>{_esc(method_note(rep, tx))}</p>")
            parts.append(f"<h2>{_esc(tx('sec_fig6'))}</h2>")
            for k, fig in enumerate(rep.figures):
                progress(0.5 + 0.5 * k / max(1, len(rep.figures)), f"figure {fig['condition']}")
                if fig["curves"]:
                    parts.append(f"<figure>{to_svg(figure_prims(rep, fig, tx))}</figure>")
                else:
                    parts.append(f"<p class=warn>{_esc(tx('no_strides', condition=fig['condition']))}</p>")
    parts.append("</body></html>")
    return "\n".join(parts)
