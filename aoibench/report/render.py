"""The report's blocks and their three renderings: Markdown and HTML through the jinja2
templates of `aoibench/report/templates/`, PDF as a typeset reportlab document.

A report is a list of blocks: `Heading`, `Para` (a little Markdown: **bold**, `code`, *em*,
lines starting with "- " are bullets), `TableBlock` (a DataFrame of strings; columns whose
every cell is a number are right-aligned in all three) and `FigureBlock` (a matplotlib figure
with the caption under it). The renderers only lay blocks out; they compute nothing.
"""

from __future__ import annotations

import base64
import html
import io
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import pandas as pd

TEMPLATES = Path(__file__).parent / "templates"
TITLE = "aoibench report"


@dataclass
class Heading:
    text: str
    level: int = 2
    kind: ClassVar[str] = "heading"


@dataclass
class Para:
    text: str  # Markdown: **bold**, `code`, *em*; a paragraph of "- " lines is a bullet list
    kind: ClassVar[str] = "para"

    @property
    def lines(self) -> list[str]:
        return [line for line in self.text.split("\n") if line.strip()]

    @property
    def bullets(self) -> list[str] | None:
        """The items, when every line is a bullet; else None."""
        lines = self.lines
        if lines and all(line.startswith("- ") for line in lines):
            return [line[2:] for line in lines]
        return None


@dataclass
class TableBlock:
    df: pd.DataFrame  # already formatted as strings
    kind: ClassVar[str] = "table"

    @property
    def align(self) -> list[str]:
        """"right" for a column of numbers (blanks and dashes allowed), else "left"."""
        return ["right" if _numeric_column(self.df[c]) else "left" for c in self.df.columns]


@dataclass
class FigureBlock:
    name: str
    caption: str
    fig: object  # matplotlib Figure
    png: bytes = field(default=b"", repr=False)
    kind: ClassVar[str] = "figure"


Block = Heading | Para | TableBlock | FigureBlock

_NUMBER = re.compile(r"^[-−+]?(\d[\d,]*(\.\d*)?|\.\d+)([eE][-+]?\d+)?%?( ± [\d.eE+-]+)?$")
_BLANK = {"", "—", "-", "n/a", "nan", "inf"}


def _numeric_column(col: pd.Series) -> bool:
    cells = [str(x).strip() for x in col]
    nums = [c for c in cells if c not in _BLANK]
    return bool(nums) and all(_NUMBER.match(c) for c in nums)


def _inline(text: str, bold: tuple[str, str], code: tuple[str, str], em: tuple[str, str]
            ) -> str:
    """Escape, then turn **bold**, `code` and *em* into the given tags."""
    s = html.escape(text, quote=False)
    s = re.sub(r"`(.+?)`", lambda m: code[0] + m.group(1) + code[1], s)
    s = re.sub(r"\*\*(.+?)\*\*", lambda m: bold[0] + m.group(1) + bold[1], s)
    return re.sub(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])",
                  lambda m: em[0] + m.group(1) + em[1], s)


def inline_html(text: str) -> str:
    return _inline(text, ("<strong>", "</strong>"), ("<code>", "</code>"), ("<em>", "</em>"))


# ---------------------------------------------------------------------------------------------
# Markdown and HTML (jinja2)


def _environment():
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATES)),
        autoescape=jinja2.select_autoescape(enabled_extensions=("html", "html.j2"),
                                            default_for_string=False),
        trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
    )
    env.filters["inline_html"] = inline_html
    env.filters["id"] = id  # tables are rendered by pandas beforehand, keyed by block
    env.filters["b64"] = lambda data: base64.b64encode(data).decode("ascii")
    return env


def md_table(block: TableBlock) -> str:
    df = block.df.map(lambda x: str(x).replace("|", "\\|"))
    return df.to_markdown(index=False, colalign=block.align, disable_numparse=True)


def render_markdown(blocks: list[Block], fig_dir: str) -> str:
    tables = {id(b): md_table(b) for b in blocks if isinstance(b, TableBlock)}
    text = _environment().get_template("report.md.j2").render(
        title=TITLE, blocks=blocks, tables=tables, fig_dir=fig_dir)
    return re.sub(r"\n{3,}", "\n\n", text).strip() + "\n"


def render_html(blocks: list[Block]) -> str:
    """One self-contained page: CSS from the template folder, figures as data: URIs."""
    tables, numeric = {}, []
    for k, b in enumerate(b for b in blocks if isinstance(b, TableBlock)):
        tid = f"table{k + 1}"
        tables[id(b)] = b.df.to_html(index=False, table_id=tid, border=0, classes="data")
        numeric += [f"#{tid} {cell}:nth-child({i + 1})" for i, a in enumerate(b.align)
                    if a == "right" for cell in ("th", "td")]
    return _environment().get_template("report.html.j2").render(
        title=TITLE, blocks=blocks, tables=tables, numeric_cells=numeric)


# ---------------------------------------------------------------------------------------------
# PDF (reportlab platypus)

FONT, FONT_MONO = "DejaVuSans", "DejaVuSansMono"


def _register_fonts() -> None:
    """DejaVu (shipped with matplotlib) so τ, ≥, ± and arrows print; registered once."""
    import matplotlib
    from reportlab.lib.fonts import addMapping
    from reportlab.pdfbase import pdfmetrics
    from reportlab.pdfbase.ttfonts import TTFont

    if FONT in pdfmetrics.getRegisteredFontNames():
        return
    ttf = Path(matplotlib.get_data_path()) / "fonts" / "ttf"
    faces = {FONT: "DejaVuSans", f"{FONT}-Bold": "DejaVuSans-Bold",
             f"{FONT}-Oblique": "DejaVuSans-Oblique",
             f"{FONT}-BoldOblique": "DejaVuSans-BoldOblique", FONT_MONO: "DejaVuSansMono"}
    for name, file in faces.items():
        pdfmetrics.registerFont(TTFont(name, str(ttf / f"{file}.ttf")))
    for bold, italic, suffix in ((0, 0, ""), (1, 0, "-Bold"), (0, 1, "-Oblique"),
                                 (1, 1, "-BoldOblique")):
        addMapping(FONT, bold, italic, FONT + suffix)


def _styles() -> dict:
    from reportlab.lib import colors
    from reportlab.lib.enums import TA_RIGHT
    from reportlab.lib.styles import ParagraphStyle

    body = ParagraphStyle("body", fontName=FONT, fontSize=9, leading=12, spaceAfter=5)
    grey = colors.HexColor("#444444")
    return {
        1: ParagraphStyle("h1", parent=body, fontSize=18, leading=22, spaceAfter=8,
                          fontName=f"{FONT}-Bold", keepWithNext=1),
        2: ParagraphStyle("h2", parent=body, fontSize=13, leading=16, spaceBefore=10,
                          spaceAfter=6, fontName=f"{FONT}-Bold", keepWithNext=1),
        3: ParagraphStyle("h3", parent=body, fontSize=10.5, leading=13, spaceBefore=6,
                          fontName=f"{FONT}-Bold", keepWithNext=1),
        "body": body,
        "bullet": ParagraphStyle("bullet", parent=body, leftIndent=12, bulletIndent=2,
                                 spaceAfter=2),
        "caption": ParagraphStyle("caption", parent=body, fontSize=8, leading=10,
                                  textColor=grey, fontName=f"{FONT}-Oblique", spaceAfter=10),
        "cell": ParagraphStyle("cell", parent=body, fontSize=7, leading=8.5, spaceAfter=0),
        "num": ParagraphStyle("num", parent=body, fontSize=7, leading=8.5, spaceAfter=0,
                              alignment=TA_RIGHT),
        "head": ParagraphStyle("head", parent=body, fontSize=7, leading=8.5, spaceAfter=0,
                               fontName=f"{FONT}-Bold"),
    }


def inline_pdf(text: str) -> str:
    """reportlab's paragraph markup of the inline Markdown."""
    return _inline(text, ("<b>", "</b>"), (f'<font face="{FONT_MONO}">', "</font>"),
                   ("<i>", "</i>"))


def _pdf_table(block: TableBlock, width: float, st: dict):
    """A table in the body font: header repeated on every page, numbers right-aligned, column
    widths after their longest cell (capped, so one long message column wraps)."""
    from reportlab.lib import colors
    from reportlab.platypus import Paragraph, Table, TableStyle

    df, align = block.df, block.align
    head = [Paragraph(inline_pdf(str(c)), st["head"]) for c in df.columns]
    body = [[Paragraph(inline_pdf(str(v)), st["num" if a == "right" else "cell"])
             for v, a in zip(row, align, strict=True)] for row in df.itertuples(index=False)]
    # A header may wrap between words, a cell up to 60 characters long does not.
    chars = [min(60, max([len(str(c)) // 2 + 1, *(len(w) + 1 for w in str(c).split()),
                          *(len(str(v)) for v in df[c])])) for c in df.columns]
    natural = [4.3 * c + 8 for c in chars]  # a character is about 4.3 pt wide at 7 pt
    widths = [w * min(1.0, width / sum(natural)) for w in natural]
    table = Table([head, *body], colWidths=widths, repeatRows=1, hAlign="LEFT")
    table.setStyle(TableStyle([
        ("BACKGROUND", (0, 0), (-1, 0), colors.HexColor("#e9edf2")),
        ("ROWBACKGROUNDS", (0, 1), (-1, -1), [colors.white, colors.HexColor("#f7f7f7")]),
        ("LINEBELOW", (0, 0), (-1, 0), 0.8, colors.HexColor("#7a8696")),
        ("LINEBELOW", (0, -1), (-1, -1), 0.5, colors.HexColor("#7a8696")),
        ("VALIGN", (0, 0), (-1, -1), "TOP"),
        ("TOPPADDING", (0, 0), (-1, -1), 1.5), ("BOTTOMPADDING", (0, 0), (-1, -1), 1.5),
        ("LEFTPADDING", (0, 0), (-1, -1), 3), ("RIGHTPADDING", (0, 0), (-1, -1), 3),
    ]))
    return table


def _pdf_figure(block: FigureBlock, width: float, height: float, st: dict):
    """The figure scaled to fit the frame (never upscaled past 100 dpi), its caption under it,
    kept on one page."""
    from reportlab.lib.utils import ImageReader
    from reportlab.platypus import Image, KeepTogether, Paragraph

    w_px, h_px = ImageReader(io.BytesIO(block.png)).getSize()
    scale = min(width / w_px, 0.78 * height / h_px, 72 / 100)
    img = Image(io.BytesIO(block.png), width=w_px * scale, height=h_px * scale)
    return KeepTogether([img, Paragraph(inline_pdf(block.caption), st["caption"])])


def _flowables(blocks: list[Block], width: float, height: float) -> list:
    from reportlab.platypus import Paragraph, Spacer

    st = _styles()
    out: list = []
    for b in blocks:
        if isinstance(b, Heading):
            p = Paragraph(inline_pdf(b.text), st[min(b.level, 3)])
            p.outline = (b.text, min(b.level, 3) - 1)  # read by _Doc.afterFlowable
            out.append(p)
        elif isinstance(b, Para):
            items = b.bullets
            if items is not None:
                out += [Paragraph(inline_pdf(x), st["bullet"], bulletText="•") for x in items]
                out.append(Spacer(1, 4))
            else:
                out += [Paragraph(inline_pdf(line), st["body"]) for line in b.lines]
        elif isinstance(b, TableBlock):
            out += [_pdf_table(b, width, st), Spacer(1, 8)]
        elif isinstance(b, FigureBlock):
            out.append(_pdf_figure(b, width, height, st))
    return out


def render_pdf(blocks: list[Block], path: Path) -> None:
    """A4 landscape (the comparison table is wide): headings in the PDF outline, page numbers
    in the footer. Figures must already hold their PNG (`FigureBlock.png`)."""
    from reportlab.lib.pagesizes import A4, landscape
    from reportlab.lib.units import cm
    from reportlab.platypus import SimpleDocTemplate

    _register_fonts()

    class _Doc(SimpleDocTemplate):
        last_level = -1

        def afterFlowable(self, flowable) -> None:  # noqa: N802 - reportlab's hook name
            outline = getattr(flowable, "outline", None)
            if outline:
                # An outline may not skip a level (h1 -> h3).
                level = self.last_level = min(outline[1], self.last_level + 1)
                key = f"h{id(flowable)}"
                self.canv.bookmarkPage(key)
                self.canv.addOutlineEntry(outline[0], key, level=level, closed=False)

    def footer(canvas, doc) -> None:
        canvas.saveState()
        canvas.setFont(FONT, 8)
        canvas.drawString(doc.leftMargin, 0.8 * cm, TITLE)
        canvas.drawRightString(doc.pagesize[0] - doc.rightMargin, 0.8 * cm,
                               f"page {doc.page}")
        canvas.restoreState()

    doc = _Doc(str(path), pagesize=landscape(A4), leftMargin=1.6 * cm, rightMargin=1.6 * cm,
               topMargin=1.4 * cm, bottomMargin=1.6 * cm, title=TITLE, author="aoibench")
    doc.build(_flowables(blocks, doc.width, doc.height), onFirstPage=footer, onLaterPages=footer)
