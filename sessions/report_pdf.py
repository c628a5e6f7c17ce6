"""The session report as PDF (fpdf2, A4 landscape; the figures of `sessions.figures` drawn as vectors; text in
DejaVu Sans, the TrueType font matplotlib ships, so θ, Δ, ° and umlauts print)."""

from __future__ import annotations

import datetime
import importlib.util
from pathlib import Path
from typing import TYPE_CHECKING

from .figures import draw_pdf
from .report import FIG_ASPECT, Progress, Report, no_progress
from .report_content import figure_prims, method_note, result_headers, sections, simulated, summary
from .report_text import Texts

if TYPE_CHECKING:
    from fpdf import FPDF


FONT = "DejaVu"


def font_files() -> dict[str, Path]:
    """DejaVu Sans (regular and bold) as shipped in matplotlib's data directory (no import of matplotlib)."""
    spec = importlib.util.find_spec("matplotlib")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("matplotlib is not installed: it ships the report's font (DejaVu Sans)")
    ttf = Path(next(iter(spec.submodule_search_locations))) / "mpl-data" / "fonts" / "ttf"
    return {"": ttf / "DejaVuSans.ttf", "B": ttf / "DejaVuSans-Bold.ttf"}


def _words(text: str) -> list[str]:
    return [w for w in text.replace("\n", " ").split(" ") if w]


def _wrap(pdf: FPDF, text: str, width: float) -> list[str]:
    """Greedy word wrap of ``text`` to ``width`` mm in the current font (a word wider than a line is cut)."""
    lines = []
    for para in (text or "").split("\n"):
        cur = ""
        for word in para.split(" "):
            cand = word if not cur else cur + " " + word
            if pdf.get_string_width(cand) <= width:
                cur = cand
                continue
            if cur:
                lines.append(cur)
            while pdf.get_string_width(word) > width and len(word) > 1:
                n = max(1, int(len(word) * width / pdf.get_string_width(word)))
                lines.append(word[:n])
                word = word[n:]
            cur = word
        lines.append(cur)
    return lines


def column_widths(pdf: FPDF, headers: list[str], rows: list[list[str]], size: float, total: float) -> list[float]:
    """Column widths (mm) filling at most ``total``: never narrower than a header's longest word
    (bold), so headers break only between words; the rest shared by how much each column wants."""
    pad = 2.0
    pdf.set_font(FONT, "B", size)
    floor = [max([pdf.get_string_width(w) for w in _words(h)] or [0.0]) + pad for h in headers]
    pdf.set_font(FONT, "", size)
    n = len(headers)
    cell_word = [max([pdf.get_string_width(w) for r in rows for w in _words(r[c])] or [0.0]) + pad for c in range(n)]
    floor = [max(f, min(cw, 0.18 * total), 6.0) for f, cw in zip(floor, cell_word, strict=True)]
    pdf.set_font(FONT, "B", size)
    want = [pdf.get_string_width(h) / 2 + pad for h in headers]   # a header may take two lines
    pdf.set_font(FONT, "", size)
    want = [min(max(w, max([pdf.get_string_width(r[c]) for r in rows] or [0.0]) + pad), 0.45 * total)
            for c, w in enumerate(want)]
    want = [max(w, f) for w, f in zip(want, floor, strict=True)]
    if sum(want) <= total:
        return want
    spare = total - sum(floor)
    extra = [w - f for w, f in zip(want, floor, strict=True)]
    return [f + (spare * e / sum(extra) if sum(extra) else 0.0) for f, e in zip(floor, extra, strict=True)]


def _pdf_table(pdf: FPDF, headers: list[str], rows: list[list[str]], size: float = 7.0) -> None:
    """A bordered table; columns sized by `column_widths` (shrinking the font if the headers' words
    do not fit), cells wrapped at spaces, the header repeated on new pages."""
    pdf.set_font(FONT, "B", size)
    while size > 5.0 and sum(max([pdf.get_string_width(w) for w in _words(h)] or [0.0]) + 2.0
                             for h in headers) > pdf.epw:
        size -= 0.5
        pdf.set_font(FONT, "B", size)
    line_h = size * 0.45
    widths = column_widths(pdf, headers, rows, size, pdf.epw)

    def row(cells: list[str], bold: bool) -> None:
        pdf.set_font(FONT, "B" if bold else "", size)
        wrapped = [_wrap(pdf, c, w - 1.6) for c, w in zip(cells, widths, strict=True)]
        h = max(len(w) for w in wrapped) * line_h + 1.2
        if pdf.get_y() + h > pdf.page_break_trigger:
            pdf.add_page()
            if not bold:
                row(headers, True)
                pdf.set_font(FONT, "", size)
        x, y = pdf.l_margin, pdf.get_y()
        for lines, w in zip(wrapped, widths, strict=True):
            if bold:
                pdf.set_fill_color(232, 232, 232)
            pdf.rect(x, y, w, h, style="DF" if bold else "D")
            for i, line in enumerate(lines):
                pdf.text(x + 0.8, y + 0.6 + line_h * (i + 0.8), line)
            x += w
        pdf.set_xy(pdf.l_margin, y + h)

    row(headers, True)
    for r in rows:
        row(r, False)


def _pdf_heading(pdf: FPDF, text: str, size: float = 10.0) -> None:
    pdf.ln(2)
    if pdf.get_y() > pdf.page_break_trigger - 25:   # no title and header alone at a page's foot
        pdf.add_page()
    pdf.set_font(FONT, "B", size)
    pdf.multi_cell(0, size * 0.5, text, align="L", new_x="LMARGIN", new_y="NEXT")


def _pdf_para(pdf: FPDF, text: str, size: float = 8.5, bold_lead: str = "") -> None:
    if bold_lead:
        pdf.set_font(FONT, "B", size)
        pdf.write(size * 0.5, bold_lead + ": ")
    pdf.set_font(FONT, "", size)
    pdf.multi_cell(0, size * 0.5, text, align="L", new_x="LMARGIN", new_y="NEXT")


def _pdf_summary(pdf: FPDF, rep: Report, tx: Texts) -> None:
    sm = summary(rep, tx)
    if simulated(rep.session["plant"]):
        pdf.set_draw_color(180, 0, 0)
        pdf.set_text_color(180, 0, 0)
        pdf.set_line_width(0.8)
        y = pdf.get_y() + 1
        pdf.rect(pdf.l_margin, y, pdf.epw, 10)
        pdf.set_font(FONT, "B", 16)
        pdf.set_xy(pdf.l_margin + 2, y + 2)
        pdf.cell(pdf.get_string_width(tx("simulated")) + 4, 6, tx("simulated"))
        pdf.set_font(FONT, "", 9)
        pdf.cell(0, 6, tx("simulated_note"))
        pdf.set_xy(pdf.l_margin, y + 12)
        pdf.set_draw_color(0, 0, 0)
        pdf.set_text_color(0, 0, 0)
        pdf.set_line_width(0.2)
    _pdf_heading(pdf, tx("summary"), 12)
    label_w = 30.0
    for k, v in sm["kv"]:
        pdf.set_font(FONT, "B", 9)
        y = pdf.get_y()
        pdf.cell(label_w, 5, k)
        pdf.set_font(FONT, "", 9)
        pdf.set_xy(pdf.l_margin + label_w, y)
        pdf.multi_cell(pdf.epw - label_w, 5, v, align="L", new_x="LMARGIN", new_y="NEXT")
    _pdf_heading(pdf, tx("results"))
    _pdf_table(pdf, result_headers(tx), sm["results"], size=8.0)
    _pdf_heading(pdf, tx("settings"))
    _pdf_para(pdf, sm["settings"])
    _pdf_para(pdf, "" if sm["diffs"] else tx("as_table_i"), bold_lead=tx("vs_table_i"))
    for d in sm["diffs"]:
        _pdf_para(pdf, "• " + d)
    pdf.ln(1)
    _pdf_para(pdf, sm["marks"], bold_lead=tx("marks"))
    _pdf_para(pdf, sm["suggestions"], bold_lead=tx("suggestions"))
    _pdf_para(pdf, sm["safety"], bold_lead=tx("safety_summary"))
    for title, text in sm["notes"]:
        _pdf_para(pdf, text or tx("notes_empty"), bold_lead=title)


def render_pdf(rep: Report, progress: Progress = no_progress, lang: str = "en") -> bytes:
    """The report as PDF (A4 landscape; DejaVu Sans, figures as vectors), in ``lang``."""
    from fpdf import FPDF

    tx = Texts(lang)
    pdf = FPDF(orientation="L", unit="mm", format="A4")
    for style, path in font_files().items():
        pdf.add_font(FONT, style, str(path))
    pdf.set_lang(lang)
    pdf.set_title(f"{tx('title')}: {tx('subtitle', code=rep.subject['code'], session=rep.session['id'])}")
    pdf.set_creation_date(datetime.datetime.fromtimestamp(rep.generated_at, datetime.UTC))
    pdf.set_auto_page_break(True, 12)
    pdf.add_page()
    pdf.set_font(FONT, "B", 15)
    pdf.cell(0, 9, f"{tx('title')}: {tx('subtitle', code=rep.subject['code'], session=rep.session['id'])}",
             new_x="LMARGIN", new_y="NEXT")
    pdf.set_font(FONT, "", 8)
    pdf.cell(0, 5, tx("generated", when=tx.when(rep.generated_at), software=rep.software), new_x="LMARGIN",
             new_y="NEXT")
    _pdf_summary(pdf, rep, tx)
    pdf.add_page()
    pdf.set_font(FONT, "B", 13)
    pdf.cell(0, 7, tx("data_pages"), new_x="LMARGIN", new_y="NEXT")
    for i, (title, headers, rows) in enumerate(sections(rep, tx)):
        _pdf_heading(pdf, title)
        _pdf_table(pdf, headers, rows)
        if i == 3:   # after the Table IV analogue
            pdf.set_font(FONT, "", 7)
            pdf.multi_cell(0, 4, method_note(rep, tx), align="L", new_x="LMARGIN", new_y="NEXT")
            for k, fig in enumerate(rep.figures):
                progress(0.5 + 0.5 * k / max(1, len(rep.figures)), f"figure {fig['condition']}")
                if not fig["curves"]:
                    continue
                # the page's width, or as wide as a whole page's height allows
                width_mm = min(pdf.epw, (pdf.page_break_trigger - pdf.t_margin - 2) / FIG_ASPECT)
                if pdf.get_y() + width_mm * FIG_ASPECT > pdf.page_break_trigger:
                    pdf.add_page()
                y = pdf.get_y()
                used = draw_pdf(pdf, figure_prims(rep, fig, tx), pdf.l_margin, y, width_mm, FONT)
                pdf.set_xy(pdf.l_margin, y + used + 2)
    return bytes(pdf.output())
